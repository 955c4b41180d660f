"""What the paper's proxy costs in insulation life: tracking against ageing, the ageing-optimal front.

The paper weighs the winding's wear by ``Q1·(Δd)²``, the squared *rate* of heating. The physics of
the insulation is Montsinger's rule (:mod:`ema_env.insulation`): a winding held hot ages, however
slowly its temperature changes. This module draws the two objectives that question is about,
per policy and point, as means over the episodes of a scenario group:

- ``tracking_input = J_tracking + J_input`` (the terminal tracking term included): the tracking and
  input part of the cost (25), what both controllers are asked to deliver;
- ``ageing = Σ_k Δa_k`` with ``Δa_k = dt · (2^{d_{k+1}/h} − 1)`` (h = 10 K): the extra ageing of the
  episode, in **seconds at ambient** (``info["ageing"]`` of the env; for a run without the ageing
  term, ``Q_life = 0``, it is recovered from the episode's ``life_consumed``, the same temperatures
  through :meth:`ema_env.insulation.InsulationModel.extra_consumed`, :func:`episode_ageing`).
  The same ageing as **hours of rated life** (``life_hours``: the fraction of the 20 000-h life of
  class-F insulation at a 40 °C ambient, :meth:`~ema_env.insulation.InsulationModel.fraction_of_ambient_seconds`,
  times 20 000 h) and as hours of rated life **per 1000 h of operation** (``life_hours_per_1000h``:
  scaled by 1000 h over the episode's duration), the second axis of the picture.

Series:

- ``optimum``: the certified optimum (:func:`controllers.solve_optimal`) at each ``Q_life`` of a
  grid, with ``Q1 = 0``: it minimises ``tracking_input + Q_life · ageing``, so its points are the
  true front and ``x + Q_life·y = J*(Q_life)`` (its certified lower bound) its supporting lines:
  no policy lies below any of them. Its left end, ``Q_life = 0`` ("ageing ignored"), is the exact
  LQT at ``Q1 = 0``: with neither ``Q1`` nor ``Q_life`` the cost does not see the winding, the
  mechanical model is the same on both thermal models, and the exact LQT is the optimum (unless
  its input saturates: then that end is left out).
- ``proxy``: the exact LQT (``exact``) and the paper's recursion (``paper``) over the ``Q1`` grid
  with ``Q_life = 0``: the paper's proxy.
- ``mpc``: the MPC over the ``Q_life`` grid with ``Q1 = 0`` (it plans with the env's cost; on
  episodes longer than :data:`MPC_MAX_STEPS` steps it is not run: one solve per step).
- ``classical``: the classical tracker (one point: it ignores both weights).

The headline (:func:`proxy_excess`): for each proxy point, the front's least ageing **at the same
tracking_input**. The front is convex (both objectives are convex in the inputs), so the chord
between two of its points lies on or above it: the chord's value at the proxy's ``x`` is an
ageing the optimum reaches at that tracking (``front_ageing``), and the excess ``proxy / front``
computed with it is a lower bound of the true excess; the supporting lines bound the front from
below (``front_ageing_lower``). The excess is also given as hours of rated life per 1000 h of
operation (``excess_hours_per_1000h``).

An episode whose optimum could not be computed at some ``Q_life`` (no plan: the solver failed) is
left out of every series of its group (``excluded``), so that every point of a group is a mean
over the same episodes; an optimum that only missed the gap tolerance keeps its plan (on the front)
and is listed in ``not_certified``.

Scenario groups (:func:`ageing_groups`): ``fig3`` (the paper's Fig. 3 episode: a constant 1-rad
reference for 3000 s, N = 300 000) and ``heldout`` (the 20 held-out episodes of
:mod:`train.evaluation.scenarios`).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ema_env.config import EnvConfig
from ema_env.insulation import InsulationModel

from .evaluation.metrics import DEFAULT_INSULATION, insulation_for, ratio
from .evaluation.optimum import Optimum, OptimumPool, episode_start
from .evaluation.policies import limit_mpc, make_policies
from .evaluation.protocol import RunConfigs, check_inputs, evaluate
from .evaluation.scenarios import Scenario, heldout_scenarios, paper_scenarios
from .io import atomic_save, atomic_write_text, write_json
from .pareto import DEFAULT_Q1_GRID, q1_label, weight_labels

__all__ = ["DEFAULT_Q_LIFE_GRIDS", "DEFAULT_Q1_GRID", "GROUPS", "MPC_MAX_STEPS", "OPTIMUM", "PROXY", "SERIES",
           "AgeingRun", "ageing_groups", "fig3_episode", "q_life_scenarios", "plan_run", "episode_ageing", "tracking_input",
           "life_hours", "ageing_points", "proxy_excess", "supporting_violations", "plot_ageing", "write_points"]

#: The grid of ``Q_life`` (1/s) of each group, from where the ageing starts to move the optimum to
#: where it dominates (the front's "ageing ignored" end is its ``Q_life = 0`` point): the ratio of
#: the two objectives sets where the weight matters. Fig. 3 (3000 s at about 10 K: tracking and
#: input ≈ 3.1e5 against ≈ 750 … 970 s at ambient): 1 … 1e3, two values per decade (on ``abs`` the
#: front bends most between 1 and 1e2); the held-out episodes (30 s under 1 K: ≈ 1.5e4 … 2e4
#: against ≈ 0.6 s): 1e3 … 1e7, one per decade.
DEFAULT_Q_LIFE_GRIDS: dict[str, tuple[float, ...]] = {
    "fig3": (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0),
    "heldout": tuple(10.0**e for e in range(3, 8)),
}
#: The scenario groups, in order.
GROUPS = ("fig3", "heldout")
#: The series, in drawing order.
OPTIMUM, PROXY, MPC_SERIES, CLASSICAL = "optimum", "proxy", "mpc", "classical"
SERIES = (OPTIMUM, PROXY, MPC_SERIES, CLASSICAL)
#: The proxy's policies (over ``Q1``, ``Q_life = 0``).
PROXY_POLICIES = ("exact", "paper")
#: The MPC runs on episodes of at most this many steps (Fig. 3's 300 000 would be one solve per step).
MPC_MAX_STEPS = 30_000
_HOURS_OF_OPERATION = 1000.0
_FIELDS = ("tracking_input", "ageing", "life_hours", "life_hours_per_1000h", "duration_s", "J", "J_star",
           "J_ratio", "J_star_gap", "rmse", "peak_temperature", "episodes")


def fig3_episode() -> Scenario:
    """The paper's Fig. 3 episode (constant 1-rad reference, N = 300 000, terminal cost, seed 0),
    without its ``Q1`` (the series set the weights)."""
    sc = paper_scenarios(3)[0]
    kwargs = {k: v for k, v in sc.env_kwargs.items() if k != "Q1"}
    return Scenario("fig3", "fig3", kwargs, sc.seed)


def ageing_groups(groups: Sequence[str] = GROUPS, heldout: int | None = None) -> dict[str, list[Scenario]]:
    """The episodes of each scenario group (``heldout``: the first that many held-out episodes;
    None: all 20).

    Raises:
        ValueError: an unknown group (naming the accepted ones).
    """
    out: dict[str, list[Scenario]] = {}
    for g in groups:
        if g == "fig3":
            out[g] = [fig3_episode()]
        elif g == "heldout":
            held = heldout_scenarios()
            out[g] = held if heldout is None else held[:heldout]
        else:
            raise ValueError(f"group must be one of {list(GROUPS)}, got {g!r}")
    return out


def _weighted(episodes: Sequence[Scenario], grid: Sequence[float], key: str, flag: str, group: str,
              other: dict[str, float]) -> list[Scenario]:
    """Every episode at every value of ``key`` (``other``: the other weights, fixed)."""
    labels = weight_labels(grid, flag)
    return [replace(ep, name=f"{ep.name}@{key.lower()}={label}", group=f"{group}:{key.lower()}={label}",
                    env_kwargs={**ep.env_kwargs, **other, key: q}) for label, q in labels.items() for ep in episodes]


def q_life_scenarios(episodes: Sequence[Scenario], q_life_grid: Sequence[float], group: str = "") -> list[Scenario]:
    """Every episode at every ``Q_life`` of the grid, with ``Q1 = 0`` (the ageing-optimal series).

    Raises:
        UsageError: naming ``--q-life``, if a value is given twice or two values would share a name.
    """
    return _weighted(episodes, q_life_grid, "Q_life", "--q-life", group, {"Q1": 0.0})


def _proxy_scenarios(episodes: Sequence[Scenario], q1_grid: Sequence[float], group: str) -> list[Scenario]:
    """Every episode at every ``Q1`` of the grid and at ``Q1 = 0`` (the front's left end), ``Q_life = 0``."""
    anchor = [replace(ep, name=f"{ep.name}@q1=0", group=f"{group}:q1=0", env_kwargs={**ep.env_kwargs, "Q1": 0.0})
              for ep in episodes]
    return anchor + _weighted(episodes, q1_grid, "Q1", "--q1", group, {})


class AgeingRun:
    """The scenarios and policies of a run (:func:`plan_run`): ``proxy`` (every group's episodes at
    ``Q1 = 0`` and over the ``Q1`` grid, ``Q_life = 0``) run by ``proxy_policies`` (exact, paper,
    classical), ``ageing`` (over the ``Q_life`` grid, ``Q1 = 0``) by ``ageing_policies`` (the MPC)
    and solved by the optimum; ``group_of``: each scenario's group, ``weight_of``: its ``Q1`` or
    ``Q_life``; ``proxy_configs``, ``ageing_configs``: their validated configurations;
    ``q_life_grids``: the grid of each group (``q_life_grid``: one for every group, or one per group)."""

    def __init__(self, groups: dict[str, list[Scenario]], q1_grid: Sequence[float],
                 q_life_grid: Sequence[float] | dict[str, Sequence[float]],
                 env_overrides: dict[str, Any] | None = None, mpc: bool = True) -> None:
        self.groups = {g: list(eps) for g, eps in groups.items()}
        self.q1_grid = tuple(float(q) for q in q1_grid)
        grids = q_life_grid if isinstance(q_life_grid, dict) else {g: q_life_grid for g in self.groups}
        self.q_life_grids = {g: tuple(float(q) for q in grids[g]) for g in self.groups}
        self.env_overrides = dict(env_overrides or {})
        self.proxy: list[Scenario] = []
        self.ageing: list[Scenario] = []
        self.group_of: dict[str, str] = {}
        self.weight_of: dict[str, float] = {}
        for g, eps in self.groups.items():
            for sc in _proxy_scenarios(eps, self.q1_grid, g):
                self.proxy.append(sc)
                self.group_of[sc.name], self.weight_of[sc.name] = g, float(sc.env_kwargs["Q1"])
            for sc in q_life_scenarios(eps, self.q_life_grids[g], g):
                self.ageing.append(sc)
                self.group_of[sc.name], self.weight_of[sc.name] = g, float(sc.env_kwargs["Q_life"])
        self.proxy_policies = make_policies([*PROXY_POLICIES, "classical"])
        self.ageing_policies = make_policies(["mpc"]) if mpc else []
        limit_mpc(self.ageing_policies, MPC_MAX_STEPS)
        self.proxy_configs: RunConfigs = check_inputs(self.proxy, self.proxy_policies, self.env_overrides)
        self.ageing_configs: RunConfigs = check_inputs(self.ageing, self.ageing_policies, self.env_overrides)


def plan_run(groups: dict[str, list[Scenario]], q1_grid: Sequence[float] = DEFAULT_Q1_GRID,
             q_life_grid: Sequence[float] | dict[str, Sequence[float]] | None = None, env_overrides: dict[str, Any] | None = None,
             mpc: bool = True) -> AgeingRun:
    """The run's scenarios, policies and configurations, validated before any work.

    Raises:
        UsageError: a ``Q1`` or ``Q_life`` given twice (naming ``--q1``/``--q-life``).
        ValueError, TypeError: a configuration that is not valid (naming the scenario and argument).
    """
    return AgeingRun(groups, q1_grid, DEFAULT_Q_LIFE_GRIDS if q_life_grid is None else q_life_grid, env_overrides,
                     mpc)


def episode_ageing(metrics: dict[str, Any], config: EnvConfig) -> float | None:
    """``Σ Δa_k`` (s at ambient) of an episode from its metrics
    (:func:`train.evaluation.metrics.episode_metrics` under ``config``): its ``ageing`` where the
    run had the ageing term, else ``life_consumed`` turned back into seconds at ambient (the same
    sum, ``Σ dt·(2^{d/h} − 1)``, scaled by :meth:`InsulationModel.fraction_of_ambient_seconds`:
    equal to round-off, about 1e-12 relative). None where the episode has neither."""
    if metrics.get("ageing") is not None:
        return float(metrics["ageing"])
    if metrics.get("life_consumed") is None:
        return None
    return float(metrics["life_consumed"]) / float(insulation_for(config).fraction_of_ambient_seconds(1.0))


def life_hours(ageing_s: float, insulation: InsulationModel = DEFAULT_INSULATION) -> float:
    """Seconds at ambient as hours of rated life (the fraction of the rated life, times it)."""
    return float(insulation.fraction_of_ambient_seconds(ageing_s)) * insulation.reference_life_h


def tracking_input(m: dict[str, Any], config: EnvConfig) -> float:
    """``J_tracking + J_input`` of a row or plan under ``config`` (from ``J`` less the weighted terms
    where only those are kept: a shipped optimum's plan has ``J``, ``J_degradation`` and
    ``life_consumed``, whence ``J_ageing = Q_life · Σ Δa``)."""
    if m.get("J_tracking") is not None and m.get("J_input") is not None:
        return float(m["J_tracking"]) + float(m["J_input"])
    if m.get("J_ageing") is not None:
        ageing_cost = float(m["J_ageing"])
    else:
        q_life = float(config.weights.Q_life)
        ageing_cost = q_life * float(episode_ageing(m, config)) if q_life > 0.0 else 0.0
    return float(m["J"]) - float(m.get("J_degradation") or 0.0) - ageing_cost


def _summary(rows: list[dict[str, Any]], configs: dict[str, EnvConfig]) -> dict[str, Any]:
    """The point of ``rows`` (one per episode: ``scenario`` and its metrics): the means of the
    module docstring."""
    ok = [r for r in rows if r.get("J") is not None]
    out: dict[str, Any] = {"episodes": len(ok)}
    if not ok:
        return {**out, **{f: None for f in _FIELDS if f != "episodes"}}
    ageing, hours, per1000, duration = [], [], [], []
    for r in ok:
        cfg = configs[r["scenario"]]
        a = episode_ageing(r, cfg)
        seconds = float(r.get("steps") or cfg.episode_steps) * cfg.model.dt
        ageing.append(a)
        hours.append(life_hours(a, insulation_for(cfg)))
        per1000.append(hours[-1] * _HOURS_OF_OPERATION * 3600.0 / seconds)
        duration.append(seconds)

    def mean(key: str) -> float | None:
        vals = [r.get(key) for r in ok]
        return None if any(v is None for v in vals) else float(np.mean(vals))

    out.update(tracking_input=float(np.mean([tracking_input(r, configs[r['scenario']]) for r in ok])), ageing=float(np.mean(ageing)),
               life_hours=float(np.mean(hours)), life_hours_per_1000h=float(np.mean(per1000)),
               duration_s=float(np.mean(duration)), J=mean("J"), J_star=mean("J_star"), J_ratio=mean("J_ratio"),
               J_star_gap=mean("J_star_gap"), rmse=mean("rmse"), peak_temperature=mean("peak_temperature"))
    return out


def _submit_optima(run: AgeingRun, pool: OptimumPool) -> dict[str, str]:
    """Start every optimum of the ``Q_life`` grid (they solve while the policies run); their keys."""
    keys = {}
    for sc, cfg in zip(run.ageing, run.ageing_configs.scenarios):
        keys[sc.name] = pool.submit(cfg, *episode_start(cfg, sc.seed))
    return keys


def ageing_points(run: AgeingRun, *, optimum_pool: OptimumPool | None = None, progress: bool = False,
                  executor: Any | None = None, phases: Any | None = None) -> list[dict[str, Any]]:
    """The points of every series (module docstring) of every group: dicts of ``group``,
    ``series``, ``policy``, ``weight`` (``"Q1"`` or ``"Q_life"``), ``value`` and the means
    ``tracking_input``, ``ageing`` (s at ambient), ``life_hours``, ``life_hours_per_1000h``,
    ``duration_s``, ``J``, ``J_star``, ``J_ratio`` (the MPC's ``J / J*`` at its ``Q_life``),
    ``J_star_gap``, ``rmse``, ``peak_temperature``, ``episodes``; the optimum's points also list the
    episodes not certified (``not_certified``), the policies' the episodes where they did not run
    (``unavailable``). ``optimum_pool``: where the optima are solved (default: one worker process,
    no cache); ``executor``, ``phases``: as :func:`train.evaluation.protocol.evaluate`.

    Raises:
        ValueError, TypeError: from :func:`~train.evaluation.protocol.evaluate`.
    """
    pool = optimum_pool if optimum_pool is not None else OptimumPool(workers=1)
    try:
        keys = _submit_optima(run, pool)
        proxy = evaluate(run.proxy, run.proxy_policies, optimum=False, configs=run.proxy_configs,
                         progress=progress, executor=executor, phases=phases)
        ageing = (evaluate(run.ageing, run.ageing_policies, optimum=False, configs=run.ageing_configs,
                           progress=progress, executor=executor, phases=phases) if run.ageing_policies else {"rows": []})
        with phases("optima") if phases is not None else contextlib.nullcontext():
            optima = {name: pool.result(key) for name, key in keys.items()}
    finally:
        if optimum_pool is None:
            pool.close()
    configs = dict(zip(run.proxy_configs.names, run.proxy_configs.scenarios))
    configs.update(zip(run.ageing_configs.names, run.ageing_configs.scenarios))
    for r in ageing["rows"]:  # the MPC's J / J* at its own Q_life
        star = optima.get(r["scenario"])
        if star is not None and star.J_star is not None and r.get("J") is not None:
            r.update(J_star=star.J_star, J_ratio=ratio(r["J"], star.J_star), J_star_gap=star.gap)
    points: list[dict[str, Any]] = []
    for g in run.groups:
        points += _group_points(run, g, proxy["rows"], ageing["rows"], optima, configs)
    return points


def _episode(name: str) -> str:
    """The episode of a scenario name (``heldout_sine_00@q_life=1e3`` → ``heldout_sine_00``)."""
    return name.split("@")[0]


def _rows_of(rows: list[dict[str, Any]], run: AgeingRun, group: str, policy: str, value: float,
             q1_zero: bool = False, excluded: frozenset[str] = frozenset()) -> list[dict[str, Any]]:
    return [r for r in rows if r["policy"] == policy and run.group_of[r["scenario"]] == group
            and run.weight_of[r["scenario"]] == value and (not q1_zero or r["scenario"].endswith("@q1=0"))
            and _episode(r["scenario"]) not in excluded]


def _unavailable(rows: list[dict[str, Any]]) -> list[dict[str, str]]:
    return [{"scenario": r["scenario"], "reason": r.get("unavailable") or "not run"} for r in rows
            if not r.get("available", True)]


def _group_points(run: AgeingRun, group: str, proxy_rows: list[dict[str, Any]], ageing_rows: list[dict[str, Any]],
                  optima: dict[str, Optimum], configs: dict[str, EnvConfig]) -> list[dict[str, Any]]:
    """The points of one group (module docstring), in the order of :data:`SERIES`. An episode
    whose optimum has no plan at some ``Q_life`` (the solver failed) is left out of every series
    of the group (``excluded``), so that all points are means over the same episodes."""
    ageing = [sc for sc in run.ageing if run.group_of[sc.name] == group]
    missing = {sc.name: {"scenario": sc.name, "reason": optima[sc.name].reason or "no plan"} for sc in ageing
               if optima[sc.name].reason or optima[sc.name].plan is None}
    excluded = frozenset(_episode(sc.name) for sc in ageing if optima[sc.name].plan is None)
    common = {"group": group, "excluded": sorted(excluded)}
    points = []
    anchor = _rows_of(proxy_rows, run, group, "exact", 0.0, q1_zero=True, excluded=excluded)
    ok = [r for r in anchor if r.get("J") is not None and not r.get("saturated_fraction") and not r.get("ended_early")]
    if ok and len(ok) == len(anchor):  # the exact LQT at Q1 = 0 is the optimum of Q_life = 0
        rows = [{**r, "J_star": r["J"], "J_ratio": 1.0, "J_star_gap": 0.0} for r in ok]
        points.append({**common, "series": OPTIMUM, "policy": OPTIMUM, "weight": "Q_life", "value": 0.0,
                       **_summary(rows, configs), "not_certified": [], "source": "exact LQT at Q1 = 0"})
    for q in run.q_life_grids[group]:
        mine = [sc for sc in ageing if run.weight_of[sc.name] == q]
        plans = [{**optima[sc.name].plan, "scenario": sc.name, "J_star": optima[sc.name].J_star,
                  "J_star_gap": optima[sc.name].gap,
                  "J_ratio": ratio(optima[sc.name].upper_bound, optima[sc.name].J_star)}
                 for sc in mine if _episode(sc.name) not in excluded]
        points.append({**common, "series": OPTIMUM, "policy": OPTIMUM, "weight": "Q_life", "value": q,
                       **_summary(plans, configs), "not_certified": [missing[sc.name] for sc in mine if sc.name in missing],
                       "source": "certified optimum"})
    for name in PROXY_POLICIES:
        for q in run.q1_grid:
            rows = _rows_of(proxy_rows, run, group, name, q, excluded=excluded)
            points.append({**common, "series": PROXY, "policy": name, "weight": "Q1", "value": q,
                           **_summary(rows, configs), "unavailable": _unavailable(rows)})
    for p in run.ageing_policies:
        for q in run.q_life_grids[group]:
            rows = _rows_of(ageing_rows, run, group, p.name, q, excluded=excluded)
            points.append({**common, "series": MPC_SERIES, "policy": p.name, "weight": "Q_life", "value": q,
                           **_summary(rows, configs), "unavailable": _unavailable(rows)})
    rows = _rows_of(proxy_rows, run, group, "classical", 0.0, q1_zero=True, excluded=excluded)
    points.append({**common, "series": CLASSICAL, "policy": "classical", "weight": "Q1", "value": 0.0,
                   **_summary(rows, configs), "unavailable": _unavailable(rows)})
    return points


# ----------------------------------------------------------------------------- the front and the headline
def _front(points: Sequence[dict[str, Any]], group: str) -> list[dict[str, Any]]:
    """The optimum's points of a group with a value, by ``Q_life``."""
    return sorted((p for p in points if p["group"] == group and p["series"] == OPTIMUM
                   and p["tracking_input"] is not None), key=lambda p: p["value"])


def _chord(front: list[dict[str, Any]], x: float) -> float | None:
    """The front's chord at ``x`` (linear between the two points around it; None outside its span)."""
    for a, b in zip(front, front[1:]):
        xa, xb = a["tracking_input"], b["tracking_input"]
        if min(xa, xb) <= x <= max(xa, xb):
            if xb == xa:
                return min(a["ageing"], b["ageing"])
            t = (x - xa) / (xb - xa)
            return float(a["ageing"] + t * (b["ageing"] - a["ageing"]))
    return None


def _lower(front: list[dict[str, Any]], x: float) -> float | None:
    """The supporting lines' bound of the front's ageing at ``x``: ``max_q (J*(q) − x) / q``."""
    vals = [(p["J_star"] - x) / p["value"] for p in front if p["value"] > 0 and p["J_star"] is not None]
    return max(vals) if vals else None


def proxy_excess(points: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """For each proxy point (every group, proxy policy and ``Q1``): the front's least ageing at
    the same ``tracking_input`` (module docstring): ``front_ageing`` (the chord: reached by the
    optimum), ``front_ageing_lower`` (the supporting lines), ``excess_ratio = ageing /
    front_ageing`` (None unless both are positive) and ``excess_hours_per_1000h``, the difference
    in hours of rated life per 1000 h of operation (None outside the front's span)."""
    out = []
    for g in dict.fromkeys(p["group"] for p in points):
        front = _front(points, g)
        for p in points:
            if p["group"] != g or p["series"] != PROXY or p["tracking_input"] is None:
                continue
            x, y = p["tracking_input"], p["ageing"]
            fy = _chord(front, x)
            scale = p["life_hours_per_1000h"] / y if y else life_hours(1.0) * _HOURS_OF_OPERATION * 3600.0 / p["duration_s"]
            out.append({
                "group": g, "policy": p["policy"], "Q1": p["value"], "tracking_input": x, "ageing": y,
                "life_hours_per_1000h": p["life_hours_per_1000h"], "front_ageing": fy,
                "front_ageing_lower": _lower(front, x),
                "front_life_hours_per_1000h": None if fy is None else fy * scale,
                "excess_ratio": y / fy if fy is not None and fy > 0 and y > 0 else None,
                "excess_hours_per_1000h": None if fy is None else (y - fy) * scale,
            })
    return out


def supporting_violations(points: Sequence[dict[str, Any]], tol: float = 1e-9) -> list[dict[str, Any]]:
    """The points below a supporting line of their group's front: ``x + q·y < J*(q)·(1 − tol)``
    for some ``Q_life = q`` of the grid (none, when the optima are certified); each with the line's
    ``Q_life`` and the shortfall."""
    bad = []
    for g in dict.fromkeys(p["group"] for p in points):
        lines = [(f["value"], f["J_star"]) for f in _front(points, g) if f["value"] > 0 and f["J_star"] is not None]
        for p in points:
            if p["group"] != g or p["tracking_input"] is None:
                continue
            for q, lb in lines:
                v = p["tracking_input"] + q * p["ageing"]
                if v < lb - tol * abs(lb):
                    bad.append({"group": g, "policy": p["policy"], "value": p["value"], "Q_life": q,
                                "shortfall": lb - v})
    return bad


# ----------------------------------------------------------------------------- picture and files
def _style(series: str, policy: str) -> dict[str, Any]:
    colours = [c["color"] for c in matplotlib.rcParams["axes.prop_cycle"]]
    if series == OPTIMUM:
        return dict(color="k", lw=2.5, marker="o", ms=5, zorder=5)
    if series == CLASSICAL:
        return dict(color=colours[3], marker="*", ms=12, ls="none", zorder=6)
    if series == MPC_SERIES:  # drawn over the front: on the linear model it is on it
        return dict(color=colours[2], lw=1.2, marker="x", ls="--", zorder=7)
    return dict(color=colours[0] if policy == "exact" else colours[1], lw=1.2, marker=".", ls="-")


def _label(series: str, policy: str) -> str:
    return {OPTIMUM: "optimum over Q_life (the front)", CLASSICAL: "classical tracker",
            MPC_SERIES: f"{policy} over Q_life"}.get(series, f"{policy} over Q1 (the proxy)")


def _limits(ax: Any, pts: list[dict[str, Any]]) -> None:
    """The axes around the front: x up to twice its last point's tracking, y over the points
    inside; a note names the points beyond the right edge (the proxy at large ``Q1``)."""
    front = [p["tracking_input"] for p in pts if p["series"] == OPTIMUM]
    if not front:
        return
    lo, hi = min(p["tracking_input"] for p in pts), 2.0 * max(front)
    inside = [p for p in pts if p["tracking_input"] <= hi]
    ys = [p["ageing"] for p in inside]
    pad = 0.06 * (max(ys) - min(ys) or abs(max(ys)) or 1.0)
    ax.set_xlim(lo / 1.15, hi)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)
    beyond = [p for p in pts if p["tracking_input"] > hi]
    if beyond:
        names = ", ".join(f"{n} at Q1 ≥ {q1_label(min(p['value'] for p in beyond if p['policy'] == n))}"
                          for n in dict.fromkeys(p["policy"] for p in beyond))
        ax.text(0.98, 0.02, f"beyond the right edge: {names}", transform=ax.transAxes, ha="right", va="bottom",
                fontsize=7)


def plot_ageing(path: str | Path, points: Sequence[dict[str, Any]], title: str) -> Path:
    """One panel per group: tracking and input cost (log) against the extra ageing (s at ambient;
    right axis: hours of rated life per 1000 h of operation), the optimum's front with its
    ``Q_life`` values, the proxy's curves with a dotted drop from each exact-LQT point to the front
    at the same tracking, the MPC and the classical tracker; the axes are those of the front
    (:func:`_limits`). Written as a PNG, atomically."""
    groups = list(dict.fromkeys(p["group"] for p in points))
    fig = Figure(figsize=(7.5 * len(groups), 5.8))
    axes = np.atleast_1d(fig.subplots(1, len(groups)))
    excess = proxy_excess(points)
    for ax, g in zip(axes, groups):
        pts = [p for p in points if p["group"] == g and p["tracking_input"] is not None]
        for key in dict.fromkeys((p["series"], p["policy"]) for p in pts):
            cur = [p for p in pts if (p["series"], p["policy"]) == key]
            ax.plot([p["tracking_input"] for p in cur], [p["ageing"] for p in cur], label=_label(*key), **_style(*key))
            if key[0] == OPTIMUM:
                for p in cur:
                    ax.annotate(f"{q1_label(p['value']) if p['value'] else '0'}", (p["tracking_input"], p["ageing"]),
                                fontsize=7, xytext=(4, 4), textcoords="offset points")
        for e in excess:
            if e["group"] == g and e["policy"] == "exact" and e["front_ageing"] is not None:
                ax.plot([e["tracking_input"]] * 2, [e["ageing"], e["front_ageing"]], color="0.5", ls=":", lw=1)
        ax.set_xscale("log")
        _limits(ax, pts)
        ax.set_xlabel("tracking + input cost  J_tracking + J_input")
        ax.set_ylabel("extra insulation ageing  Σ Δa  (s at ambient)")
        dur = next((p["duration_s"] for p in pts if p.get("duration_s")), None)
        if dur:
            k = life_hours(1.0) * _HOURS_OF_OPERATION * 3600.0 / dur
            sec = ax.secondary_yaxis("right", functions=(lambda y, k=k: y * k, lambda h, k=k: h / k))
            sec.set_ylabel("hours of rated life per 1000 h of operation (class F, 40 °C, 20 000 h)")
        n = max((p["episodes"] for p in pts), default=0)
        ax.set_title(f"{g} ({n} episode{'s' if n != 1 else ''}, {dur:g} s each; lower left is better)" if dur else g)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=12 if len(groups) > 1 else 9)  # one panel: the title's two lines fit its width
    fig.tight_layout()
    path = Path(path)
    atomic_save(path, lambda p: fig.savefig(p, dpi=100, format="png"), suffix=".png")
    return path


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def write_points(out_dir: str | Path, points: Sequence[dict[str, Any]], record: dict[str, Any]) -> list[Path]:
    """``pareto_ageing.csv`` (a row per point), ``excess.csv`` (:func:`proxy_excess`, a row per proxy
    point) and ``pareto_ageing.json`` (the points, the excess, the command and the configuration),
    atomically."""
    out = Path(out_dir)
    cols = ["group", "series", "policy", "weight", "value", *_FIELDS]
    lines = [",".join(cols)] + [",".join(_cell(p.get(c)) for c in cols) for p in points]
    atomic_write_text(out / "pareto_ageing.csv", "\n".join(lines) + "\n")
    excess = proxy_excess(points)
    ecols = list(excess[0]) if excess else ["group", "policy", "Q1"]
    elines = [",".join(ecols)] + [",".join(_cell(e.get(c)) for c in ecols) for e in excess]
    atomic_write_text(out / "excess.csv", "\n".join(elines) + "\n")
    write_json(out / "pareto_ageing.json", {**record, "points": list(points), "excess": excess})
    return [out / "pareto_ageing.csv", out / "excess.csv", out / "pareto_ageing.json"]
