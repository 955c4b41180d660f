"""The evaluation protocol: every policy on every scenario, on exactly the same episodes (same
reference, same initial state), deterministically, through the one rollout engine.

Ratios (``None`` where the denominator is missing, zero or not finite):

- ``J_ratio = J / J*``: to the optimum of the model being simulated (:mod:`.optimum`): the exact
  LQT on the linear thermal model, the certified optimum (its lower bound) on ``"abs"``, with
  ``J_star``, ``J_star_gap`` and ``J_star_source`` beside it. Where the policies see only a noisy
  output (``observation="output"``) on the linear model, or the plant is disturbed
  (``process_noise``, ``temperature_noise``), ``J*`` is the **full-information** exact LQT on the
  same episode (the same noise), which the evaluation adds as the row
  ``exact_full_information``: ``J / J*`` is then the price of measuring less;
- ``J_ratio_exact = J / J_exact``: to the exact finite-horizon LQT of the same episode (the
  project's earlier reference; the same as ``J_ratio`` on the linear model).

A policy that cannot be designed for a scenario (e.g. an infinite-horizon design whose Riccati
equation has no accurate stabilising solution there) gets a row with ``available = False`` and
the reason; the others still run.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, as_completed, wait
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from controllers import LQTPolicy
from ema_env.batched import run_network_policy
from ema_env.config import EnvConfig, make_config

from .metrics import METRICS, episode_metrics, ratio
from .optimum import Optimum, OptimumPool, episode_start
from .policies import AGENT_INTERFACE_KEYS, AnalyticRows, MPCRows, PolicyEntry, design_policies
from .rollout import CHUNK_BYTES, Episode, _seeded_core, runs_compiled, simulate
from .scenarios import Scenario

__all__ = ["WEIGHT_KEYS", "RunConfigs", "scenario_configs", "agent_config", "check_inputs", "Unit", "UnitResult",
           "plan_units", "run_unit", "trace_stride", "WARM_UP_STEPS", "warm_up", "evaluate"]

#: Weight kwargs: they change the cost, not the dynamics (a trajectory of a weight-blind policy
#: can be re-costed under other weights instead of re-simulated).
WEIGHT_KEYS = ("Q", "R", "Q1", "S_N", "P_N", "terminal_cost")


@dataclass(frozen=True)
class RunConfigs:
    """The configurations of a run, validated once (:func:`check_inputs`) and passed down: every
    scenario's (``scenarios``, in the order of the scenarios, named ``names``) and every agent's
    for it (``agents``: ``{(agent, scenario): config}``), built with ``env_overrides``."""

    names: tuple[str, ...]
    scenarios: tuple[EnvConfig, ...]
    agents: dict[tuple[str, str], EnvConfig]
    env_overrides: dict[str, Any]

    def check(self, scenarios: Sequence[Scenario], policies: Sequence[PolicyEntry]) -> None:
        """Raise ``ValueError`` unless these are the configurations of ``scenarios`` and ``policies``."""
        if tuple(sc.name for sc in scenarios) != self.names:
            raise ValueError(f"configs are those of the scenarios {list(self.names)}, not of "
                             f"{[sc.name for sc in scenarios]}")
        missing = [(p.name, n) for p in policies if p.kind == "agent" for n in self.names if (p.name, n) not in self.agents]
        if missing:
            raise ValueError(f"configs lack the agents' configurations {missing}")


def _config(kwargs: dict[str, Any], built: dict[str, EnvConfig] | None) -> EnvConfig:
    """``make_config(**kwargs)``, once per distinct kwargs in ``built`` (kwargs that are not plain
    JSON, e.g. an array, are built each time)."""
    if built is None:
        return make_config(**kwargs)
    try:
        key = json.dumps(kwargs, sort_keys=True)
    except (TypeError, ValueError):
        return make_config(**kwargs)
    if key not in built:
        built[key] = make_config(**kwargs)
    return built[key]


def scenario_configs(scenarios: Sequence[Scenario], env_overrides: dict[str, Any] | None = None,
                     built: dict[str, EnvConfig] | None = None) -> list[EnvConfig]:
    """The configuration of every scenario with the overrides applied, all validated before any
    episode runs (``built``: configurations already built, by their kwargs, shared and extended).

    Raises:
        ValueError, TypeError: from :func:`ema_env.make_config`, prefixed with the scenario's name.
    """
    out = []
    for sc in scenarios:
        try:
            out.append(_config({**sc.env_kwargs, **(env_overrides or {})}, built))
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"scenario {sc.name}: {exc}") from None
    return out


def agent_config(agent: Any, kwargs: dict[str, Any], scenario_config: EnvConfig | None = None,
                 built: dict[str, EnvConfig] | None = None) -> EnvConfig:
    """The configuration an agent runs a scenario with: the scenario's kwargs and the agent's
    observation/action interface (:data:`AGENT_INTERFACE_KEYS`), checked against the spaces it was
    trained on (``ValueError`` naming what differs). An agent trained with ``q1_range`` (conditioned
    on the trade-off) gets ``q1_range = (Q1, Q1)`` with the scenario's ``Q1`` (from
    ``scenario_config``, the configuration of ``kwargs``, when given): it observes ``log10 Q1`` of
    the scenario, whose cost and episode are unchanged. ``built``: as :func:`scenario_configs`."""
    interface = {k: agent.env_kwargs[k] for k in AGENT_INTERFACE_KEYS if k in agent.env_kwargs}
    if agent.env_kwargs.get("q1_range") is not None:  # conditioned on Q1: it observes the scenario's
        scenario = scenario_config if scenario_config is not None else _config(kwargs, built)
        q1 = float(scenario.weights.Q1[0, 0])
        interface["q1_range"] = (q1, q1)  # a single value: no draw, the episode is the scenario's
    config = _config({**kwargs, **interface}, built)
    agent.check_env(config)
    return config


def check_inputs(
    scenarios: Sequence[Scenario], policies: Sequence[PolicyEntry], env_overrides: dict[str, Any] | None = None,
    configs: Sequence[EnvConfig] | None = None,
) -> RunConfigs:
    """Every scenario's configuration and every agent's configuration for it, validated before any
    episode runs, each distinct one built once (``configs``: the scenarios' configurations when
    the caller has built them already, :func:`scenario_configs` with the same overrides).

    Raises:
        ValueError, TypeError: naming the scenario (and agent) and the argument.
    """
    env_overrides = dict(env_overrides or {})
    built: dict[str, EnvConfig] = {}
    if configs is None:
        configs = scenario_configs(scenarios, env_overrides, built)
    elif len(configs) != len(scenarios):
        raise ValueError(f"configs has {len(configs)} configurations for {len(scenarios)} scenarios")
    agent_configs = {}
    for sc, config in zip(scenarios, configs):
        for p in policies:
            if p.kind != "agent":
                continue
            try:
                agent_configs[p.name, sc.name] = agent_config(p.spec, {**sc.env_kwargs, **env_overrides}, config,
                                                              built)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"scenario {sc.name}, agent {p.name}: {exc}") from None
    return RunConfigs(tuple(sc.name for sc in scenarios), tuple(configs), agent_configs, env_overrides)


def _dynamics_key(kwargs: dict[str, Any], seed: int) -> str:
    dyn = {k: v for k, v in kwargs.items() if k not in WEIGHT_KEYS}
    return json.dumps(dyn, sort_keys=True, default=str) + f"|{seed}"


@dataclass(frozen=True)
class Unit:
    """One independent part of a run: the model-based policies (``agent`` None) on one group of
    scenarios that share the dynamics and the episode, or one agent on every group (``groups``:
    tuples of scenario indices; an agent is loaded once per worker that runs it)."""

    groups: tuple[tuple[int, ...], ...]
    agent: str | None = None

    @property
    def members(self) -> tuple[int, ...]:
        """The scenario indices of every group, in order."""
        return tuple(i for g in self.groups for i in g)


@dataclass
class UnitResult:
    """What a unit gives back, per member (in the order of ``members``): each policy's metrics
    (:func:`episode_metrics` under the configuration it ran), the episodes asked for
    (``episodes``: the kept scenarios', as :class:`~train.evaluation.rollout.Episode` or thinned
    :class:`~train.evaluation.rollout.Trace`), the reasons of the policies that did not run
    (``unavailable``), whether the exact LQT's episode is the optimum of the linear model
    (``exact_is_optimum``: no input saturated, not ended early; None where it did not run), and
    the seconds it spent by family (``analytic``, ``mpc``, ``agents``)."""

    metrics: list[dict[str, dict[str, float]]]
    episodes: list[dict[str, Any]]
    unavailable: list[dict[str, str]]
    exact_is_optimum: list[bool | None]
    seconds: dict[str, float]


def run_unit(scenarios: Sequence[Scenario], configs: Sequence[EnvConfig], entries: Sequence[PolicyEntry],
             keep: Sequence[bool], sizes: Sequence[int], progress: Any = None,
             points: int | None = None) -> UnitResult:
    """Run one :class:`Unit`: ``entries`` (the model-based policies, or one agent: its ``spec``
    the loaded agent or an :class:`~train.evaluation.parallel.AgentFolder`) on the members'
    ``scenarios`` with their ``configs`` (an agent's configurations for them), in groups of
    ``sizes`` consecutive members; the episodes of members whose ``keep`` is true are returned
    (``points``: as :class:`~train.evaluation.rollout.Trace` of about that many points,
    :func:`trace_stride`). Each episode is reduced to its metrics as soon as it is complete, so
    that the unit holds only the trajectories it returns. Runs in this process or a worker's."""
    out = _Collector(configs, keep, points)
    bounds = np.cumsum([0, *sizes])
    t0 = time.perf_counter()
    if entries[0].kind == "agent":
        from .parallel import AgentFolder

        agent = entries[0].spec.load() if isinstance(entries[0].spec, AgentFolder) else entries[0].spec
        for a, b in zip(bounds[:-1], bounds[1:]):
            _run_agent(scenarios[a:b], configs[a:b], entries[0].name, agent, out.view(a), progress)
        seconds = {"agents": time.perf_counter() - t0}
    else:
        mpc = 0.0
        for a, b in zip(bounds[:-1], bounds[1:]):
            mpc += _run_model_based(scenarios[a:b], configs[a:b], list(range(b - a)), entries, out.view(a),
                                    out.unavailable[a:b], progress)
        seconds = {"analytic": time.perf_counter() - t0 - mpc, "mpc": mpc}
    return UnitResult(out.metrics, out.episodes, out.unavailable, out.exact, seconds)


def trace_stride(config: EnvConfig, points: int) -> int:
    """The stride of a kept episode thinned to about ``points`` points
    (:meth:`~train.evaluation.rollout.Episode.thinned`): ``max(1, (N + 1) // points)``, the
    decimation of :func:`~train.evaluation.plots.plot_trajectories` for a whole episode of ``config``."""
    return max(1, (config.episode_steps + 1) // int(points))


class _Collector:
    """A unit's results, filled one episode at a time (:meth:`add`): each episode's metrics under
    its member's configuration, whether the exact LQT's is the optimum, and the episode itself
    only for a kept member (thinned with ``points``)."""

    def __init__(self, configs: Sequence[EnvConfig], keep: Sequence[bool], points: int | None) -> None:
        self.configs = list(configs)
        self.keep = list(keep)
        self.points = points
        n = len(self.configs)
        self.metrics: list[dict[str, dict[str, float]]] = [{} for _ in range(n)]
        self.episodes: list[dict[str, Any]] = [{} for _ in range(n)]
        self.unavailable: list[dict[str, str]] = [{} for _ in range(n)]
        self.exact: list[bool | None] = [None] * n

    def add(self, j: int, name: str, ep: Episode) -> None:
        """Member ``j``'s episode of policy ``name`` (run under the member's configuration)."""
        config = self.configs[j]
        self.metrics[j][name] = episode_metrics(ep, config)
        if name == "exact":
            self.exact[j] = _exact_is_optimum(ep, config)
        if self.keep[j]:
            self.episodes[j][name] = ep if self.points is None else ep.thinned(trace_stride(config, self.points))

    def view(self, offset: int) -> Callable[[int, str, Episode], None]:
        """:meth:`add` for the members of a group starting at ``offset`` (indexed from 0 there)."""
        return lambda j, name, ep: self.add(offset + j, name, ep)


def _run_agent(scenarios: Sequence[Scenario], configs: Sequence[EnvConfig], name: str, agent: Any,
               record: Callable[[int, str, Episode], None], progress: Any) -> None:
    """An agent on one group: it ignores the weights (simulated once, costed per scenario) unless
    it is conditioned on Q1: then it observes each scenario's and acts on it. Each episode goes
    to ``record(member, name, episode)``."""
    conditioned = agent.env_kwargs.get("q1_range") is not None
    first = None
    for j, (sc, aconfig) in enumerate(zip(scenarios, configs)):
        if first is None or conditioned:
            first = simulate(aconfig, sc.seed, [agent.rows(aconfig, 1)], progress=progress)[0]
            record(j, name, first)
        else:
            record(j, name, first.recosted(aconfig))
            if progress is not None:
                progress(aconfig.episode_steps)


def _exact_is_optimum(exact: Episode, config: EnvConfig) -> bool:
    """Whether the exact LQT's episode is the optimum of the linear model: its terminal cost on (as
    it is designed), no ageing term in the cost (``Q_life = 0``: the LQT minimises a quadratic
    cost), no input saturated, not ended early."""
    limit = config.action_limit * (1 - 1e-12)
    return bool(config.terminal_cost and config.weights.Q_life == 0.0 and not exact.terminated
                and not np.any(np.abs(exact.U) >= limit))


def plan_units(scenarios: Sequence[Scenario], policies: Sequence[PolicyEntry],
               env_overrides: dict[str, Any]) -> list[Unit]:
    """The units of a run: scenarios that differ only in their weights form a group (they share
    the dynamics and the episode: their model-based policies run as rows of one batched
    simulation, and each episode is costed under its own scenario's weights); the model-based
    policies of each group, then each agent on every group."""
    groups: dict[str, list[int]] = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault(_dynamics_key({**sc.env_kwargs, **env_overrides}, sc.seed), []).append(i)
    every = tuple(tuple(g) for g in groups.values())
    units = [Unit((g,)) for g in every] if any(p.kind in ("analytic", "mpc") for p in policies) else []
    return units + [Unit(every, p.name) for p in policies if p.kind == "agent"]


def _unit_args(unit: Unit, scenarios: Sequence[Scenario], run: RunConfigs, policies: Sequence[PolicyEntry],
               keep: set[str], portable: bool) -> tuple:
    """The arguments of :func:`run_unit` for ``unit`` (``portable``: for a worker process: an agent
    loaded from a folder travels as its :class:`~train.evaluation.parallel.AgentFolder`)."""
    from .parallel import AgentFolder

    scen = [scenarios[i] for i in unit.members]
    flags = [sc.name in keep for sc in scen]
    sizes = [len(g) for g in unit.groups]
    if unit.agent is None:
        return (scen, [run.scenarios[i] for i in unit.members], [p for p in policies if p.kind in ("analytic", "mpc")],
                flags, sizes)
    entry = next(p for p in policies if p.name == unit.agent)
    folder = AgentFolder.of(entry.spec) if portable else None
    if folder is not None:
        entry = replace(entry, spec=folder)
    return scen, [run.agents[unit.agent, sc.name] for sc in scen], [entry], flags, sizes


def _unit_steps(unit: Unit, args: tuple) -> int:
    """The steps the progress bar counts for a unit (as the in-process run counts them)."""
    configs = args[1]
    return configs[0].episode_steps if unit.agent is None else sum(c.episode_steps for c in configs)


def _unit_cost(unit: Unit, args: tuple) -> float:
    """A rough cost of a unit, to start the longest first: its steps, an MPC row about five plain rows."""
    configs, entries = args[1], args[2]
    if unit.agent is not None:
        return float(sum(c.episode_steps for c in configs))
    mpc = sum(1 for p in entries if p.kind == "mpc" for c in configs
              if p.max_steps is None or c.episode_steps <= p.max_steps)
    return float(configs[0].episode_steps) * (1 + 5 * mpc)


def _run_units(units: list[Unit], scenarios: Sequence[Scenario], run: RunConfigs, policies: Sequence[PolicyEntry],
               keep: set[str], executor: Any, bar: Any, points: int | None = None,
               after: Sequence[Future] = (), here_after: Future | None = None) -> list[UnitResult]:
    """Every unit's result, in the order of ``units``: in this process (``executor`` None), else
    on the executor, the costliest first; an executor whose ``agents_here`` is true leaves the
    agents' units to this process, which runs them meanwhile (its agents are loaded: a worker
    would first import torch and load them again). ``points``: :func:`run_unit`'s. ``after``:
    jobs on the executor (:func:`warm_up`) that end before the units are given to it;
    ``here_after``: the one that ends before this process runs its own (the ``"step"`` part: the
    kernels its agents' rows run, compiled once for the machine rather than here too)."""
    if executor is None:
        return [run_unit(*_unit_args(u, scenarios, run, policies, keep, portable=False), progress=bar.update,
                         points=points) for u in units]
    here = [j for j, u in enumerate(units) if u.agent is not None and getattr(executor, "agents_here", False)]
    away = [j for j in range(len(units)) if j not in here]
    args = {j: _unit_args(units[j], scenarios, run, policies, keep, portable=True) for j in away}
    order = sorted(away, key=lambda j: -_unit_cost(units[j], args[j]))
    jobs: dict[Future, int] = {}
    failed: list[BaseException] = []

    def submit() -> None:
        wait(after)  # (a warm-up that failed only compiled less)
        try:
            for j in order:
                jobs[executor.submit(run_unit, *args[j], None, points)] = j
        except BaseException as exc:  # noqa: BLE001 - raised again by the caller's thread
            failed.append(exc)

    submitter = threading.Thread(target=submit, name="submit-units", daemon=True)
    submitter.start()  # the units go to the workers once they are warm; this process runs its own meanwhile
    results: list[UnitResult | None] = [None] * len(units)
    try:
        if here and here_after is not None:
            wait([here_after])  # (a warm-up that failed only compiled less)
        for j in here:
            results[j] = run_unit(*_unit_args(units[j], scenarios, run, policies, keep, portable=False),
                                  progress=bar.update, points=points)
        submitter.join()
        if failed:
            raise failed[0]
        for job in as_completed(jobs):
            j = jobs[job]
            results[j] = job.result()
            bar.update(_unit_steps(units[j], args[j]))
    finally:
        submitter.join()
        for job in jobs:
            job.cancel()
    return results  # type: ignore[return-value]


#: Steps of the short episode the workers warm up on (:func:`warm_up`).
WARM_UP_STEPS = 200
#: The parts of :func:`warm_up`, in the order they are given to the workers.
WARM_UP_PARTS = ("step", "designs", "rollouts")


def warm_up(part: str, scenario: Scenario, env_overrides: dict[str, Any], entries: Sequence[PolicyEntry],
            networks: bool = False) -> None:
    """Compile kernels in a worker (or load them from numba's disk cache), one of the complementary
    :data:`WARM_UP_PARTS`, on a short copy of ``scenario`` (:data:`WARM_UP_STEPS`):

    - ``"step"``: the env's step (:func:`ema_env._kernels.step_rows`, which every rollout calls)
      and, with ``networks``, the loop of the trained agents' actors
      (:func:`ema_env.batched.run_network_policy`);
    - ``"designs"``: the paper's recursion (its policies designed) and the MPC's solver (stepped);
    - ``"rollouts"``: the other analytic policies of ``entries`` designed and run in the compiled loop.

    Workers that start with different parts compile each kernel once, where each would compile
    all of them for its first unit (a fresh clone has no cache); with a cache, each loads what the
    others compiled. Nothing is returned or written but numba's cache.

    Raises:
        ValueError: an unknown ``part``.
    """
    if part not in WARM_UP_PARTS:
        raise ValueError(f"part must be one of {WARM_UP_PARTS}, got {part!r}")
    kwargs = {**scenario.env_kwargs, **env_overrides}  # (capped after the overrides: they may set the steps)
    kwargs["episode_steps"] = min(int(kwargs.get("episode_steps", WARM_UP_STEPS)), WARM_UP_STEPS)
    config = make_config(**kwargs)
    analytic = [p for p in entries if p.kind == "analytic"]
    paper = [p for p in analytic if p.spec is not None and p.spec[0] == "paper"]
    scen, configs = [scenario], [config]

    def ignore(*args: Any) -> None:
        return None

    if part == "step":
        core = _seeded_core(config, [scenario.seed])[0]
        core.step(np.zeros(1))
        if networks and config.observation == "state":  # (a one-layer network: the loop's one specialisation)
            width = core.observe().shape[1]
            run_network_policy(core, [(np.zeros((1, width)), np.zeros(1), "none")], steps=1)
        return
    if part == "rollouts":
        rest = [p for p in analytic if p not in paper]
        if rest:
            _run_model_based(scen, configs, [0], rest, ignore, [{}], None)
        return
    ref = _seeded_core(config, [scenario.seed])[1][0]  # (read-only, as the rollouts' references: the same types)
    for pol in design_policies(paper, config)[0]:
        with contextlib.suppress(RuntimeError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError):
            pol.design(ref)
    mpc = [p for p in entries if p.kind == "mpc"]
    if mpc:
        _run_model_based(scen, configs, [0], mpc, ignore, [{}], None)


def _solves_optima(configs: Sequence[EnvConfig], optimum: bool) -> bool:
    """Whether :func:`evaluate` starts certified optima at once (``"abs"`` without process noise)."""
    return optimum and any(c.model.thermal_model == "abs" and not _process_noise(c) for c in configs)


def start_warm_ups(executor: Any, scenarios: Sequence[Scenario], policies: Sequence[PolicyEntry],
                   env_overrides: dict[str, Any] | None = None, networks: bool = False,
                   optimum: bool = True, configs: Sequence[EnvConfig] | None = None) -> dict[str, Future]:
    """:func:`warm_up`'s parts, in the order of :data:`WARM_UP_PARTS`, on a
    :class:`~train.evaluation.parallel.LocalPool` of two or more workers (none otherwise: a Ray
    cluster's workers do not share a disk cache), for a run of ``policies`` (the model-based ones
    are warmed up) on ``scenarios``; ``networks``: the run has trained agents, whose actors this
    process runs in the compiled loop. None while certified optima are solved at the run's start
    (``optimum`` on ``"abs"``: they come first on the workers). Call it before the agents load: the
    workers compile meanwhile. ``configs``: the scenarios' (:func:`scenario_configs`, built here
    by default). Returns the futures by part; give them to :func:`evaluate` (``warm_ups``)."""
    from .parallel import LocalPool

    overrides = dict(env_overrides or {})
    model_based = [p for p in policies if p.kind in ("analytic", "mpc")]
    if not isinstance(executor, LocalPool) or executor.workers < 2 or not (model_based or networks):
        return {}
    if _solves_optima(scenario_configs(scenarios, overrides) if configs is None else configs, optimum):
        return {}
    units = plan_units(scenarios, model_based, overrides)
    first = scenarios[units[0].members[0]] if units else scenarios[0]
    parts = ["step"] if networks else []
    if sum(1 for u in units if u.agent is None) >= 2:
        parts += ["designs", "rollouts"]
    return {part: executor.submit(warm_up, part, first, overrides, model_based, networks) for part in parts}


def evaluate(
    scenarios: Sequence[Scenario],
    policies: Sequence[PolicyEntry],
    *,
    env_overrides: dict[str, Any] | None = None,
    keep_trajectories: Sequence[str] = (),
    progress: bool = False,
    optimum: bool = True,
    optimum_pool: OptimumPool | None = None,
    configs: RunConfigs | None = None,
    executor: Any | None = None,
    phases: Any | None = None,
    trajectory_points: int | None = None,
    warm_ups: dict[str, Future] | None = None,
) -> dict[str, Any]:
    """Run every policy on every scenario; returns ``{"rows": [...], "trajectories": {...},
    "optima": {scenario: Optimum}}``.

    ``rows``: one dict per (policy, scenario): the metrics of :mod:`train.evaluation.metrics`,
    the ratios of the module docstring, ``available`` and ``unavailable`` (the reason, or "").
    ``env_overrides`` (e.g. ``{"thermal_model": "abs"}``) apply to every scenario; every
    scenario's configuration is validated before the first step (and each agent's fit to it), or
    given as ``configs`` (:func:`check_inputs` of these scenarios, policies and overrides).
    Episodes of the scenarios named in ``keep_trajectories`` are returned as
    ``{scenario: {policy: Episode}}`` (with ``trajectory_points``: thinned to about that many
    points for a plot, :class:`~train.evaluation.rollout.Trace`, :func:`trace_stride`; no other
    episode is held longer than it takes to compute its metrics). ``optimum``: compute ``J*`` (``optimum_pool``: where the
    certified optima are solved; default one worker process, no cache). ``executor``: run the
    independent units (:func:`plan_units`) on it (:mod:`train.evaluation.parallel`: worker
    processes or Ray tasks; the results are the same, bit for bit, as in this process, the
    default). ``phases``: a :class:`~train.evaluation.parallel.Phases` that collects the wall
    time of ``rollouts``, ``optima`` (waiting for them) and ``rows`` here, and the rollouts' seconds by family
    (``rollouts_analytic``, ``rollouts_mpc``, ``rollouts_agents``: in the workers, with an
    executor) in ``phases.work``. ``warm_ups``: the futures of :func:`start_warm_ups` (started
    before the agents loaded; default: started here).

    Raises:
        ValueError, TypeError: a scenario or agent configuration that is not valid (naming it);
            ``configs`` of other scenarios, agents or overrides; ``trajectory_points`` below 1.
    """
    if trajectory_points is not None and (isinstance(trajectory_points, bool) or int(trajectory_points) < 1):
        raise ValueError(f"trajectory_points must be an integer >= 1 or None, got {trajectory_points!r}")
    if configs is None:
        run = check_inputs(scenarios, policies, env_overrides)
    else:
        run = configs
        run.check(scenarios, policies)
        if env_overrides is not None and dict(env_overrides) != run.env_overrides:
            raise ValueError(f"env_overrides {env_overrides!r} differ from the configs' {run.env_overrides!r}")
    from .parallel import Phases

    clock = phases if phases is not None else Phases()
    env_overrides = run.env_overrides
    sc_configs = list(run.scenarios)
    model_based = [p for p in policies if p.kind in ("analytic", "mpc")]
    agents = [p for p in policies if p.kind == "agent"]
    pool = optimum_pool if optimum_pool is not None or not optimum else OptimumPool(workers=1)
    own_pool = optimum and optimum_pool is None
    # J*: the certified optima of "abs" start solving at once, beside the simulations
    optima: dict[int, Any] = {}
    if _solves_optima(sc_configs, optimum):
        for i, (sc, cfg) in enumerate(zip(scenarios, sc_configs)):
            if cfg.model.thermal_model == "abs" and not _process_noise(cfg):
                optima[i] = pool.submit(cfg, *episode_start(cfg, sc.seed))
    units = plan_units(scenarios, policies, env_overrides)
    if warm_ups is None:
        warm = start_warm_ups(executor, scenarios, policies, env_overrides, networks=bool(agents), optimum=optimum,
                              configs=sc_configs)
    else:
        warm = dict(warm_ups)
    groups = {g for u in units for g in u.groups}
    total = sum(sc_configs[g[0]].episode_steps for g in groups) * (1 if model_based else 0)
    total += sum(c.episode_steps for c in sc_configs) * len(agents)
    bar = tqdm(total=total, unit="step", unit_scale=True, desc="evaluating", file=sys.stderr, leave=False,
               disable=not progress)
    metrics: list[dict[str, dict[str, float]]] = [{} for _ in scenarios]
    episodes: list[dict[str, Episode]] = [{} for _ in scenarios]
    unavailable: list[dict[str, str]] = [{} for _ in scenarios]
    exact_ok: list[bool | None] = [None] * len(scenarios)
    try:
        with clock("rollouts"):
            results = _run_units(units, scenarios, run, policies, set(keep_trajectories), executor, bar,
                                 trajectory_points, after=list(warm.values()), here_after=warm.get("step"))
        for unit, res in zip(units, results):  # merged in the order of the units
            for j, i in enumerate(unit.members):
                metrics[i].update(res.metrics[j])
                episodes[i].update(res.episodes[j])
                unavailable[i].update(res.unavailable[j])
                if res.exact_is_optimum[j] is not None:
                    exact_ok[i] = res.exact_is_optimum[j]
            for family, seconds in res.seconds.items():
                clock.work[f"rollouts_{family}"] = clock.work.get(f"rollouts_{family}", 0.0) + seconds
        stars: list[Optimum | None] = []
        with clock("optima"):
            for i, (sc, cfg) in enumerate(zip(scenarios, sc_configs)):
                if not optimum:
                    stars.append(None)
                elif i in optima:
                    stars.append(pool.result(optima[i]))
                elif needs_full_information(cfg):
                    stars.append(_full_information_optimum(metrics[i].get(FULL_INFORMATION)))
                else:
                    stars.append(_linear_optimum(cfg, sc, metrics[i].get("exact"), exact_ok[i], pool))
    finally:
        bar.close()
        if own_pool:
            pool.close()
    with clock("rows"):
        rows, kept = _rows(scenarios, policies, metrics, episodes, unavailable, stars, keep_trajectories)
    return {"rows": rows, "trajectories": kept,
            "optima": {sc.name: star for sc, star in zip(scenarios, stars) if star is not None}}


def _rows(scenarios: Sequence[Scenario], policies: Sequence[PolicyEntry], metrics: list[dict[str, dict[str, float]]],
          episodes: list[dict[str, Episode]], unavailable: list[dict[str, str]], stars: list[Optimum | None],
          keep_trajectories: Sequence[str]) -> tuple[list[dict[str, Any]], dict[str, dict[str, Episode]]]:
    """The rows of :func:`evaluate` (per scenario, its policies in order, then the
    full-information reference where it ran) and the kept trajectories."""
    rows: list[dict[str, Any]] = []
    kept: dict[str, dict[str, Episode]] = {}
    for i, sc in enumerate(scenarios):
        J_exact = metrics[i]["exact"]["J"] if "exact" in metrics[i] else None
        star = stars[i]
        J_star = None if star is None else star.J_star
        names = [p.name for p in policies] + ([FULL_INFORMATION] if FULL_INFORMATION in metrics[i]
                                              or FULL_INFORMATION in unavailable[i] else [])
        for name in names:
            row: dict[str, Any] = {"policy": name, "scenario": sc.name, "group": sc.group}
            if name in metrics[i]:
                row.update(metrics[i][name])
                row["J_ratio"] = ratio(row["J"], J_star)
                row["J_ratio_exact"] = ratio(row["J"], J_exact)
                row.update(available=True, unavailable="")
            else:
                row.update({m: None for m in METRICS})
                row.update(J_ratio=None, J_ratio_exact=None, available=False, unavailable=unavailable[i][name])
            row.update(J_star=J_star, J_star_gap=None if star is None else star.gap,
                       J_star_source="" if star is None else star.source)
            rows.append(row)
        if sc.name in keep_trajectories:
            kept[sc.name] = {name: episodes[i][name] for name in names if name in episodes[i]}
    return rows, kept


#: The full-information reference row (the exact LQT given the true state) added where the policies
#: see only ``y`` or the plant is disturbed: ``J*`` there.
FULL_INFORMATION = "exact_full_information"


def _process_noise(config: EnvConfig) -> bool:
    return config.process_std > 0 or config.temperature_std > 0


def needs_full_information(config: EnvConfig) -> bool:
    """Whether ``J*`` is the full-information LQT's cost: the env shows ``y`` (the price of
    measuring less) on the linear model, or the plant is disturbed (no certified deterministic
    optimum applies)."""
    return _process_noise(config) or (config.observation == "output" and config.model.thermal_model == "linear")


def _full_information_optimum(plan: dict[str, float] | None) -> Optimum:
    """``J*`` from the metrics of the full-information LQT's episode (``plan``; None: it could not run)."""
    if plan is None:
        return Optimum(None, None, None, "full-information LQT", 0.0, "the full-information LQT could not run")
    return Optimum(plan["J"], plan["J"], 0.0, "full-information LQT", 0.0, plan=plan)


def _linear_optimum(config: EnvConfig, scenario: Scenario, exact: dict[str, float] | None, exact_is_optimum: bool | None,
                    pool: OptimumPool) -> Optimum:
    """``J*`` on the linear thermal model: the exact LQT's cost (``exact``: the metrics of its
    episode) when it is the optimum (terminal cost on, as it is designed, and no input saturated:
    ``exact_is_optimum``), else the certified bounded optimum."""
    if exact is not None and exact_is_optimum:
        return Optimum(exact["J"], exact["J"], 0.0, "exact LQT", 0.0, plan=exact)
    return pool.result(pool.submit(config, *episode_start(config, scenario.seed)))


def _rows_per_simulation(config: EnvConfig) -> int:
    """Analytic rows of one scenario designed and run together in the compiled loop: as many as
    keep their laws (7 numbers per step: ``K_k``, ``f_k``) and trajectories (13 per step: the
    state, the input and the five cost terms) within :data:`~train.evaluation.rollout.CHUNK_BYTES`
    (every row of a scenario for the short episodes; at least one)."""
    N = config.episode_steps
    return max(1, CHUNK_BYTES // (8 * (7 * N + 6 * (N + 1) + 6 * N)))


def _run_model_based(scenarios: Sequence[Scenario], configs: Sequence[EnvConfig], members: list[int],
                     entries: Sequence[PolicyEntry], record: Callable[[int, str, Episode], None],
                     unavailable: list[dict[str, str]], progress: Any) -> float:
    """The analytic and MPC policies of the scenarios ``members`` (same dynamics and episode)
    under the first one's configuration, each episode costed under its own scenario's and given
    to ``record(member, policy, episode)``; the reasons of those that cannot run into
    ``unavailable``. The analytic rows that run in the compiled loop run scenario by scenario
    (designed, run and reduced before the next scenario's are designed: a long episode's laws and
    trajectories are not all held at once); the rows stepped in Python (the MPC, estimators) run
    together in one simulation. Returns the seconds the MPC rows spent choosing their actions."""
    analytic = [p for p in entries if p.kind == "analytic"]
    mpc = [p for p in entries if p.kind == "mpc"]
    base, seed = configs[members[0]], scenarios[members[0]].seed
    steps = [0]  # the most steps of a compiled row (the progress of a run without Python rows)

    def deliver(i: int, name: str, ep: Episode) -> None:
        steps[0] = max(steps[0], ep.steps)
        record(i, name, ep if i == members[0] else ep.recosted(configs[i]))

    def stream(ctl: AnalyticRows, owners: list[tuple[int, str]]) -> None:
        """``ctl``'s rows in the compiled loop, each episode delivered as it completes."""
        def done(r: int, ep: Episode) -> None:
            if r not in ctl.failed:  # (a row whose design failed ran u = 0: not its policy's episode)
                deliver(*owners[r], ep)

        simulate(base, seed, [ctl], on_episode=done)
        for r, reason in ctl.failed.items():
            unavailable[owners[r][0]][owners[r][1]] = reason

    owners: list[tuple[int, str]] = []  # (scenario index, policy name) of each row stepped in Python
    controllers: list[Any] = []
    loop_pols: list[Any] = []
    per_run = _rows_per_simulation(base)
    for i in members:
        pols, failed = design_policies(analytic, configs[i])
        unavailable[i].update(failed)
        names = [(i, p.name) for p in analytic if p.name not in failed]
        if not pols:
            continue
        if not runs_compiled(AnalyticRows(pols[:1], base)):
            owners += names
            loop_pols += pols
            continue
        for a in range(0, len(pols), per_run):  # (released as they have run: their designs with them)
            chunk, pols[a : a + per_run] = pols[a : a + per_run], [None] * len(pols[a : a + per_run])
            stream(AnalyticRows(chunk, base), names[a : a + per_run])
            del chunk
    rows_ctl = AnalyticRows(loop_pols, base) if loop_pols else None
    if rows_ctl is not None:
        controllers.append(rows_ctl)
    for i in members:  # the full-information reference where the policies see y or the plant is noisy
        if needs_full_information(configs[i]):
            try:
                ref = AnalyticRows([LQTPolicy(configs[i], estimator="kalman" if configs[i].observation == "output"
                                              else None)], base, full_information=True)
            except (ValueError, RuntimeError) as exc:
                unavailable[i][FULL_INFORMATION] = f"{type(exc).__name__}: {exc}"
                continue
            if runs_compiled(ref):
                stream(ref, [(i, FULL_INFORMATION)])
            else:
                controllers.append(ref)
                owners.append((i, FULL_INFORMATION))
    for i in members:
        for p in mpc:
            budget = p.max_steps
            if budget is not None and configs[i].episode_steps > budget:
                unavailable[i][p.name] = (f"not run: N = {configs[i].episode_steps} steps is above its budget of "
                                          f"{budget} (one QP per step); name it with --policy to run it")
                continue
            try:
                controllers.append(MPCRows(configs[i], **p.spec))
                owners.append((i, p.name))
            except (ValueError, RuntimeError) as exc:
                unavailable[i][p.name] = f"{type(exc).__name__}: {exc}"
    if not owners:
        if progress is not None and steps[0]:
            progress(steps[0])
        return 0.0
    eps = simulate(base, seed, controllers, progress=progress)
    failed_rows = dict(rows_ctl.failed) if rows_ctl is not None else {}
    estimates = []  # per row: the controller's state estimates (observation="output")
    for c in controllers:
        est = None if c.estimator is None else c.estimator.estimates()
        estimates += [None if est is None else est[:, j] for j in range(c.rows)]
    for r, ((i, name), ep) in enumerate(zip(owners, eps)):
        if r in failed_rows:
            unavailable[i][name] = failed_rows[r]
            continue
        if estimates[r] is not None:
            ep = replace(ep, estimates=estimates[r][: ep.steps])
        deliver(i, name, ep)
        eps[r] = None  # (reduced: its trajectory is no longer held here)
    return float(sum(np.sum(c.controller.step_times()["wall"]) for c in controllers if isinstance(c, MPCRows)))
