"""The paper's trade-off drawn as a Pareto front: how much tracking does a slower winding wear cost?

For a grid of ``Q1`` (default ``1e2 … 1e10``, one point per decade) every policy runs the same
episodes (by default the 20 held-out episodes of :mod:`train.evaluation.scenarios`) with that
``Q1`` in its cost: the analytic designs are re-derived for each ``Q1``, trained agents keep what
they learned (an agent conditioned on ``Q1`` reads it from its observation). Each policy gives one
point per ``Q1``, averaged over the episodes:

- ``tracking_input``: ``J − J_degradation``, the tracking and input part of the cost (25)
  (terminal tracking term included), and
- ``degradation``: ``J_degradation / Q1``, i.e. ``Σ Δd_k² + Δd_N²`` (K²): the rate-of-degradation
  term the paper weighs by ``Q1``,

so that ``J = tracking_input + Q1 · degradation``. The optimum of the simulated model (:mod:`
train.evaluation.optimum`: the exact LQT on the linear model, the certified optimum on
``"abs"``) minimises exactly this weighted sum at each ``Q1``: its points trace the **Pareto
front** of the two objectives, and no policy can lie below any of the front's supporting lines
``x + Q1·y = J*(Q1)`` (up to the certified gap). The engineering view is beside it: tracking
RMSE against the peak winding temperature and the insulation life consumed (Montsinger's rule,
:mod:`ema_env.insulation`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from .errors import UsageError
from .evaluation.metrics import ratio
from .evaluation.optimum import OptimumPool
from .evaluation.policies import PolicyEntry
from .evaluation.protocol import RunConfigs, evaluate
from .evaluation.scenarios import Scenario, q1_name
from .io import atomic_save, atomic_write_text, write_json

__all__ = ["DEFAULT_Q1_GRID", "OPTIMUM", "q1_label", "weight_labels", "pareto_scenarios", "pareto_points", "plot_pareto", "write_points"]

DEFAULT_Q1_GRID = tuple(10.0**e for e in range(2, 11))
#: The name of the optimum's points.
OPTIMUM = "optimum"
_FIELDS = ("tracking_input", "degradation", "J", "J_star", "J_ratio", "J_star_gap", "rmse", "peak_temperature",
           "sum_dd2", "life_consumed", "episodes")


def q1_label(q1: float) -> str:
    """The name of a ``Q1`` in scenario names: one digit where that is exact (``1e8``, ``2e8``: the
    names of the default grid), else the shortest digits that read back as the same float
    (``1.5e8``, ``1.4563484775012444e2``), so that distinct values never share a name."""
    q1 = float(q1)
    short = q1_name(q1)
    if float(short) == q1:
        return short
    return np.format_float_scientific(q1, unique=True, trim="-", exp_digits=1).replace("+", "")


def pareto_scenarios(episodes: Sequence[Scenario], q1_grid: Sequence[float]) -> list[Scenario]:
    """Every episode at every ``Q1`` of the grid (the group of a scenario is its ``Q1``).

    Raises:
        UsageError: naming ``--q1``, if a value is given twice or two values would share a name.
    """
    return [replace(ep, name=f"{ep.name}@q1={label}", group=f"q1={label}",
                    env_kwargs={**ep.env_kwargs, "Q1": q}) for label, q in weight_labels(q1_grid).items()
            for ep in episodes]


def weight_labels(grid: Sequence[float], flag: str = "--q1") -> dict[str, float]:
    """The grid's values by their names in scenario names (:func:`q1_label`), in order.

    Raises:
        UsageError: naming ``flag``, if a value is given twice or two values would share a name.
    """
    labels: dict[str, float] = {}
    for q in grid:
        label = q1_label(q)
        if label in labels:
            same = "is given twice" if labels[label] == float(q) else f"and {labels[label]!r} share the name {label!r}"
            raise UsageError(f"{flag}: {float(q)!r} {same}; give distinct values")
        labels[label] = float(q)
    return labels


def _point(rows: list[dict[str, Any]], q1: float) -> dict[str, Any]:
    ok = [r for r in rows if r.get("J") is not None]
    out: dict[str, Any] = {"Q1": q1, "episodes": len(ok)}
    if not ok:
        return {**out, **{f: None for f in _FIELDS if f != "episodes"}}
    mean = lambda key: float(np.mean([r[key] for r in ok])) if all(r.get(key) is not None for r in ok) else None  # noqa: E731
    out.update(
        tracking_input=float(np.mean([r["J"] - r["J_degradation"] for r in ok])),
        degradation=float(np.mean([r["J_degradation"] / q1 for r in ok])),
        J=mean("J"), J_star=mean("J_star"), J_ratio=mean("J_ratio"), J_star_gap=mean("J_star_gap"),
        rmse=mean("rmse"), peak_temperature=mean("peak_temperature"), sum_dd2=mean("sum_dd2"),
        life_consumed=mean("life_consumed"),
    )
    return out


def pareto_points(
    episodes: Sequence[Scenario],
    policies: Sequence[PolicyEntry],
    q1_grid: Sequence[float] = DEFAULT_Q1_GRID,
    *,
    env_overrides: dict[str, Any] | None = None,
    optimum_pool: OptimumPool | None = None,
    progress: bool = False,
    configs: RunConfigs | None = None,
    executor: Any | None = None,
    phases: Any | None = None,
) -> list[dict[str, Any]]:
    """One point per policy and ``Q1`` (module docstring), and the optimum's points (policy
    :data:`OPTIMUM`, from the optimal plans); each a dict of ``policy``, ``Q1`` and the fields
    ``tracking_input``, ``degradation``, ``J``, ``J_star``, ``J_ratio``, ``J_star_gap``, ``rmse``,
    ``peak_temperature``, ``sum_dd2``, ``life_consumed`` (means over the episodes) and ``episodes``;
    the optimum's points also list the episodes whose optimum was not certified to the gap
    tolerance (``not_certified``: scenario and reason). Where the solver failed there is no
    plan and the policies' mean ``J / J*`` at that ``Q1`` is undefined; where only the gap was
    missed the plan is on the front and ``J*`` is its (still valid) lower bound, so the policies'
    ratios over-state their distance from the optimum by at most that gap. ``configs``: the
    configurations of :func:`pareto_scenarios` of the same episodes and grid, validated already
    (:func:`train.evaluation.protocol.check_inputs`); by default they are built here.
    ``executor``, ``phases``: as :func:`train.evaluation.protocol.evaluate` (the grid's units,
    each held-out episode's rollouts over the whole grid and each cell's optimum, on worker
    processes or Ray tasks; the same points, bit for bit, as in this process).

    Raises:
        UsageError: a ``Q1`` given twice (:func:`pareto_scenarios`).
        ValueError, TypeError: a scenario or agent configuration that is not valid (naming it).
    """
    scen = pareto_scenarios(episodes, q1_grid)
    res = evaluate(scen, policies, env_overrides=env_overrides, optimum=True, optimum_pool=optimum_pool,
                   progress=progress, configs=configs, executor=executor, phases=phases)
    q_of = {s.name: s.env_kwargs["Q1"] for s in scen}
    points = []
    for p in policies:
        for q in q1_grid:
            rows = [r for r in res["rows"] if r["policy"] == p.name and q_of[r["scenario"]] == q]
            points.append({"policy": p.name, **_point(rows, float(q))})
    for q in q1_grid:
        plans, missing = [], []
        for s in scen:
            if q_of[s.name] != q:
                continue
            star = res["optima"].get(s.name)
            if star is not None and star.plan is not None:
                plans.append({**star.plan, "J_star": star.J_star, "J_ratio": ratio(star.upper_bound, star.J_star), "J_star_gap": star.gap})
            if star is None or star.reason:
                missing.append({"scenario": s.name, "reason": star.reason if star is not None else "not solved"})
        points.append({"policy": OPTIMUM, **_point(plans, float(q)), "not_certified": missing})
    return points


def plot_pareto(path: str | Path, points: Sequence[dict[str, Any]], title: str) -> Path:
    """Three panels, one curve per policy through its ``Q1`` points: the front in the plane
    (tracking and input cost, Σ Δd²) with the optimum's curve as the front (log-log); tracking
    RMSE against the peak winding temperature; and against the extra insulation life consumed
    (with a note on the panel when some is negative, as on the linear thermal model). Written as a
    PNG, atomically."""
    fig = Figure(figsize=(17, 5.5))
    ax1, ax2, ax3 = fig.subplots(1, 3)
    names = list(dict.fromkeys(p["policy"] for p in points))
    # matplotlib's 10 default colours, then again dashed with another marker: no two curves alike
    colours = [c["color"] for c in matplotlib.rcParams["axes.prop_cycle"]]
    curve = 0
    for name in names:
        pts = [p for p in points if p["policy"] == name and p["tracking_input"] is not None]
        if not pts:
            continue
        front = name == OPTIMUM
        if front:
            style = dict(color="k", lw=2.5, marker="o", ms=5, zorder=5)
        else:
            lap, c = divmod(curve, len(colours))
            style = dict(color=colours[c], lw=1.2, marker=".x+"[lap % 3], ls=("-", "--", ":")[lap % 3])
            curve += 1
        ax1.plot([p["tracking_input"] for p in pts], [p["degradation"] for p in pts],
                 label=name + (" (front)" if front else ""), **style)
        rmse = [p["rmse"] for p in pts]
        ax2.plot(rmse, [p["peak_temperature"] for p in pts], label=name, **style)
        ax3.plot(rmse, [p["life_consumed"] for p in pts], label=name, **style)
        if front:
            for p in pts:
                ax1.annotate(q1_label(p["Q1"]), (p["tracking_input"], p["degradation"]), fontsize=7,
                             xytext=(4, 4), textcoords="offset points")
    ax1.set_xlabel("tracking + input cost  J − J_degradation")
    ax1.set_ylabel("rate of degradation  Σ Δd²  (K²)")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_title("the trade-off over Q1 (lower left is better)")
    ax2.set_ylabel("peak winding temperature above ambient (K)")
    ax2.set_title("peak temperature")
    ax3.set_ylabel("extra insulation life consumed (fraction)")
    ax3.set_title("insulation ageing (Montsinger; class F, 40 °C)")
    if any((p.get("life_consumed") or 0.0) < 0 for p in points):  # ema_env.insulation
        ax3.text(0.02, 0.02, "below 0: the linear thermal model lets a current\ncool the winding below ambient",
                 transform=ax3.transAxes, fontsize=7, va="bottom")
    for ax in (ax2, ax3):
        ax.set_xlabel("tracking RMSE (rad)")
        ax.set_xscale("log")
        # about a decade of RMSE: label 1-2-5 ticks in plain numbers (matplotlib's minor labels overlap)
        ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_minor_locator(LogLocator(base=10, subs=(3.0, 4.0, 6.0, 7.0, 8.0, 9.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
    for ax in (ax1, ax2, ax3):
        ax.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    atomic_save(path, lambda p: fig.savefig(p, dpi=100, format="png"), suffix=".png")
    return path


def write_points(out_dir: str | Path, points: Sequence[dict[str, Any]], record: dict[str, Any]) -> list[Path]:
    """``pareto.csv`` (a row per policy and Q1) and ``pareto.json`` (the points, the command and the
    configuration), atomically."""
    out = Path(out_dir)
    cols = ["policy", "Q1", *_FIELDS]
    lines = [",".join(cols)]
    for p in points:
        lines.append(",".join("" if p.get(c) is None else repr(p[c]) if isinstance(p[c], float) else str(p[c])
                              for c in cols))
    atomic_write_text(out / "pareto.csv", "\n".join(lines) + "\n")
    write_json(out / "pareto.json", {**record, "points": list(points)})
    return [out / "pareto.csv", out / "pareto.json"]
