"""``ema-degradation reproduce --figure 2|3``: the paper's Fig. 2 and Fig. 3, and a check of its
qualitative claims (§4.3) on the numbers.

Fig. 2: square reference (amplitude 1 rad, period 100 s; the paper does not print it), N = 30000.
Fig. 3: constant 1-rad reference, N = 300000. Both for Q1 ∈ {1e2, 1e8, 1e9}, with the paper's
recursion (``--method paper``, default) and/or the exact optimum (``--method exact``).

Claims checked (the paper: "by increasing the value of Q1 the steady state error increases and
the maximal temperature value decreases"; "for Q1 = 1e9 the settling time is greater"):

- peak temperature decreases with Q1;
- steady-state error increases with Q1 — mean |θ_l − r| over the settled part: for Fig. 3 the
  samples in [N/2, 0.99 N) (the last 1 % is the terminal phase of the finite horizon), for Fig. 2
  the samples between 60 % and 90 % of every half-period (a tracker that sees the future
  reference starts moving before the next edge);
- (Fig. 3 only, where the paper states it) settling time increases with Q1 — time until θ_l
  first comes within 2 % of the step of its final value (at 0.99 N). The final value, not the
  reference: with a steady-state error above 2 % a band around the reference is never reached.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .evaluation.plots import plot_trajectories
from .evaluation.policies import make_policies
from .evaluation.protocol import evaluate, scenario_configs
from .evaluation.rollout import Episode
from .evaluation.scenarios import Scenario, cap_horizon, paper_scenarios

__all__ = ["METHODS", "COLORS", "figure_scenarios", "claim_metrics", "check_claims", "reproduce", "plot_figure"]

METHODS = ("paper", "exact")
#: Line colours per Q1 in the reproduced figures.
COLORS = {"Q1 = 100": "tab:blue", "Q1 = 1e+08": "tab:orange", "Q1 = 1e+09": "tab:green"}


def figure_scenarios(figure: int, horizon: int | None = None) -> list[Scenario]:
    """The scenarios of Fig. ``figure`` (2 or 3), capped at ``horizon`` steps."""
    return cap_horizon(paper_scenarios(figure), horizon)


def _settling_time(y: np.ndarray, start: int, stop: int, size: float, dt: float) -> float:
    """Seconds after ``start`` until ``y`` first comes within ``2 %·|size|`` of ``y[stop − 1]``."""
    inside = np.flatnonzero(np.abs(y[start:stop] - y[stop - 1]) <= 0.02 * abs(size))
    return float(inside[0] * dt)


def claim_metrics(traj: Episode, figure: int, dt: float) -> dict[str, float]:
    """Peak temperature, steady-state error and settling time of one run (module docstring)."""
    y = traj.Z[:, 3]
    e = y - traj.r[: traj.Z.shape[0]]
    N = traj.U.shape[0]
    if figure == 3:
        ss = float(np.mean(np.abs(e[N // 2 : int(0.99 * N)])))
        settle = _settling_time(y, 0, int(0.99 * N), traj.r[0] - y[0], dt)
        return {"peak_temperature": float(traj.Z[:, 5].max()), "steady_state_error": ss, "settling_time": settle}
    r = traj.r[: N + 1]
    edges = np.flatnonzero(np.diff(r) != 0) + 1
    bounds = np.concatenate([[0], edges, [N + 1]])
    ss_parts = [np.abs(e[a + int(0.6 * (b - a)) : a + int(0.9 * (b - a))]) for a, b in zip(bounds[:-1], bounds[1:])]
    ss = float(np.mean(np.concatenate(ss_parts)))
    return {"peak_temperature": float(traj.Z[:, 5].max()), "steady_state_error": ss}


def check_claims(per_q1: dict[float, dict[str, float]]) -> dict[str, dict[str, Any]]:
    """Monotonicity of the claims over increasing Q1: each entry has the values and ``holds``."""
    q1s = sorted(per_q1)
    out = {}
    for key, direction in (("peak_temperature", "decreases"), ("steady_state_error", "increases"),
                           ("settling_time", "increases")):
        if key not in per_q1[q1s[0]]:
            continue
        vals = [per_q1[q][key] for q in q1s]
        if direction == "decreases":
            holds = all(a > b for a, b in zip(vals, vals[1:]))
        else:
            holds = all(a < b for a, b in zip(vals, vals[1:]))
        out[key] = {"claim": f"{key} {direction} with Q1", "values": dict(zip([f"{q:g}" for q in q1s], vals)),
                    "holds": bool(holds)}
    return out


def reproduce(figure: int, methods: Sequence[str], horizon: int | None = None, progress: bool = False,
              ) -> tuple[list[Scenario], dict[str, Any], dict[str, dict[float, Episode]]]:
    """Run Fig. ``figure`` with ``methods``; returns the scenarios, the evaluation result and the
    episodes as ``{method: {Q1: Episode}}``."""
    scen = figure_scenarios(figure, horizon)
    res = evaluate(scen, make_policies(list(methods)), keep_trajectories=[s.name for s in scen], progress=progress)
    runs: dict[str, dict[float, Episode]] = {m: {} for m in methods}
    for s in scen:
        for m in methods:
            runs[m][s.env_kwargs["Q1"]] = res["trajectories"][s.name][m]
    return scen, res, runs


def plot_figure(path: str | Path, figure: int, scenarios: Sequence[Scenario], runs: dict[str, dict[float, Episode]]) -> Path:
    """The reproduced figure: one column per method, a line per ``Q1`` (:func:`plot_trajectories`)."""
    dt = scenario_configs(scenarios[:1])[0].model.dt
    first = next(iter(next(iter(runs.values())).values()))
    ref = "square reference, amplitude 1 rad, period 100 s" if figure == 2 else "constant 1-rad reference"
    panels = {f"{m} LQT": {f"Q1 = {q1:g}": ep for q1, ep in per_q1.items()} for m, per_q1 in runs.items()}
    return plot_trajectories(path, panels, dt, f"Fig. {figure} reproduced: {ref}, N = {first.steps} (Ts = {dt} s)",
                             colors=COLORS, dpi=110)
