"""The main job: how do these policies trade tracking against winding wear?

Runs the analytic controllers (the exact LQT, the paper's recursion, infinite-horizon, causal
and classical variants, a zero policy), the degradation-aware MPC and the trained agents given (by default those in
``train/pretrained/`` trained on the thermal model being compared) on the evaluation suite
(:mod:`train.evaluation`), measures each against the optimum of the simulated model
(``J / J*``: the exact LQT on the linear model, the certified optimum on ``"abs"``; the old ratio
``J / J_exact`` beside it), writes ``results.csv``, ``summary.csv``, ``results.json`` and
``timing.json``, and plots the load position (with the reference) and the winding temperature,
one line per policy, for one scenario of each kind (``trajectories_<scenario>.png``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .evaluation.optimum import OptimumPool
from .evaluation.parallel import Phases, peak_rss_mb
from .evaluation.plots import MAX_POINTS, plot_trajectories
from .evaluation.policies import PolicyEntry
from .evaluation.protocol import RunConfigs, check_inputs, evaluate
from .evaluation.results import write_results
from .evaluation.scenarios import Scenario
from .io import write_json
from .rl.agents import agent_thermal_model, read_agent_config

__all__ = ["PLOT_SCENARIOS", "split_by_thermal_model", "compare"]

#: One scenario of each kind is plotted.
PLOT_SCENARIOS = ("fig2_q1=1e8", "fig3_q1=1e8", "heldout_random_steps_00", "heldout_square_00", "heldout_sine_00")


def split_by_thermal_model(agents: Sequence[Path], thermal_model: str,
                           observation: str = "state") -> tuple[list[Path], list[tuple[str, str]]]:
    """The agents trained on ``thermal_model`` and ``observation`` (their ``config.yml`` env kwargs,
    defaults ``"linear"`` and ``"state"``), and ``(name, "key=value")`` of the others: an agent
    that measured only the outputs is compared on output observations, where the model-based
    policies act on Kalman estimates, and not beside full-state policies."""
    keep, other = [], []
    for folder in agents:
        model = agent_thermal_model(folder)
        seen = str((read_agent_config(Path(folder)).get("env_kwargs") or {}).get("observation", "state"))
        if model != thermal_model:
            other.append((Path(folder).name, f"thermal_model:{model}"))
        elif seen != observation:
            other.append((Path(folder).name, f"observation:{seen}"))
        else:
            keep.append(Path(folder))
    return keep, other


def compare(
    scenarios: Sequence[Scenario],
    policies: Sequence[PolicyEntry],
    out_dir: str | Path,
    record: dict[str, Any],
    *,
    env_overrides: dict[str, Any] | None = None,
    plots: bool = True,
    progress: bool = False,
    optimum: bool = True,
    optimum_pool: OptimumPool | None = None,
    configs: RunConfigs | None = None,
    executor: Any | None = None,
    phases: Phases | None = None,
    warm_ups: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], list[Path]]:
    """Evaluate ``policies`` on ``scenarios``, write the results and plots into ``out_dir``;
    returns the evaluation result and the files written. ``configs``: the run's configurations
    validated already (:func:`train.evaluation.protocol.check_inputs` of the same scenarios,
    policies and ``env_overrides``); by default they are built here. ``executor``: where the
    independent units run (:func:`train.evaluation.protocol.evaluate`; default this process).
    ``phases``: collects the wall time by phase (:class:`train.evaluation.parallel.Phases`:
    ``configs`` when they are built here, ``rollouts``, ``optima``, ``rows``, ``writing``, ``plots``),
    written to ``timing.json`` with
    the rollouts' seconds by policy family and the peak memory so far.

    Raises:
        ValueError, TypeError: a scenario or agent configuration that is not valid (naming it).
    """
    t0 = time.perf_counter()
    clock = phases if phases is not None else Phases()
    with clock("configs"):
        run = configs if configs is not None else check_inputs(scenarios, policies, env_overrides)
    dt = {name: c.model.dt for name, c in zip(run.names, run.scenarios)}
    keep = [name for name in PLOT_SCENARIOS if name in dt] if plots else []
    # the plotted episodes come back thinned to the plot's points (a worker ships no whole trajectory)
    result = evaluate(scenarios, policies, env_overrides=env_overrides, keep_trajectories=keep, progress=progress,
                      optimum=optimum, optimum_pool=optimum_pool, configs=run, executor=executor, phases=clock,
                      trajectory_points=MAX_POINTS, warm_ups=warm_ups)
    out = Path(out_dir)
    with clock("writing"):
        paths = write_results(out, result, record)
    with clock("plots"):
        for name in keep:
            paths.append(plot_trajectories(out / f"trajectories_{name}.png", {name: result["trajectories"][name]},
                                           dt[name],
                                           f"{name}: load position and winding temperature, one line per policy"))
    write_json(out / "timing.json", {"wall_time_s": time.perf_counter() - t0, "phases_s": dict(clock.seconds),
                                     "work_s": dict(clock.work), "peak_rss_MB": peak_rss_mb()})
    paths.append(out / "timing.json")
    return result, paths
