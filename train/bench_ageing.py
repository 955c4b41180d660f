"""``ema-degradation bench ageing``: the certified optimum with the insulation ageing in the cost.

:func:`controllers.solve_optimal` on one episode (N = 3000, the ``sine`` reference, seed 1,
``Q1 = 1e8``, ``terminal_cost=True``) on both thermal models, from a cold winding (``d_0 = 0``)
and a hot one (``d_0 = 20`` K, the initial state's ``d`` set so), for

- ``Q_life = 0`` (the paper's cost; its plan's ageing is the episode's *free ageing*),
  ``Q_life = 1e3`` and ``1e5`` (the ageing in the cost);
- the budget form, ``life_budget`` 0.999 and 0.99 × the free ageing (a budget that binds, and one
  that binds hard: its multiplier ``μ`` is reported).

- the paper's Fig. 3 episode on ``abs`` (N = 300 000, constant reference, ``Q1 = 0``) at each
  ``Q_life`` of the ageing front's Fig. 3 grid (:data:`train.pareto_ageing.DEFAULT_Q_LIFE_GRIDS`),
  solved on a truncated horizon ("Long horizons" in :mod:`controllers.optimal`); the process's
  peak resident memory after them (it includes the cases above, which are far smaller).

Each case is timed in CPU seconds of this process (``time.process_time``: Clarabel is
single-threaded; the machine's load stretches wall time, not CPU time) with its gap, solves, node
groups and sign-pattern cuts (``abs``; cuts in the budget form) and the ageing of its plan. Goals: every case within ``gap_tol = 1e-3`` and
≤ 10 CPU seconds (N = 3000; the budget form as fast as the ageing in the cost); Fig. 3 within
the gap, ≤ 600 CPU seconds and 12 GB (the goals of ``bench optimal``'s Fig. 3).
"""

from __future__ import annotations

import time
from typing import Any

__all__ = ["AGEING_CASES", "BUDGET_FRACTIONS", "FIG3_GB_GOAL", "FIG3_SECONDS_GOAL", "SECONDS_GOAL", "bench_ageing",
           "print_ageing"]

#: The ``Q_life`` of the cases with the ageing in the cost (0: the free ageing's case).
AGEING_CASES = (0.0, 1e3, 1e5)
#: The budgets of the budget form, as fractions of the free ageing.
BUDGET_FRACTIONS = (0.999, 0.99)
#: Goal of every case's CPU seconds (N = 3000).
SECONDS_GOAL = 10.0
#: Goals of the Fig. 3 cases: CPU seconds per case, and the process's peak memory (GB).
FIG3_SECONDS_GOAL = 600.0
FIG3_GB_GOAL = 12.0
_EPISODE = {"episode_steps": 3000, "terminal_cost": True, "Q1": 1e8, "reference": "sine"}
_SEED = 1


def _case(thermal: str, d0: float, q_life: float = 0.0, budget: float | None = None) -> tuple[dict[str, Any], Any]:
    """One solve: its row, and its result."""
    from controllers import solve_optimal
    from ema_env.config import make_config

    from .evaluation.optimum import episode_start

    cfg = make_config(**_EPISODE, thermal_model=thermal, Q_life=q_life)
    ref, z0 = episode_start(cfg, _SEED)
    z0 = z0.copy()
    z0[5] = d0
    t0 = time.process_time()
    res = solve_optimal(cfg, reference=ref, z0=z0, life_budget=budget)
    cpu = time.process_time() - t0
    row = {"thermal_model": thermal, "d0": d0, "Q_life": q_life, "life_budget": budget,
           "cpu_seconds": cpu, "gap": res.gap, "solves": len(res.history), "n_groups": res.n_groups,
           "n_cuts": res.history[-1].get("n_cuts"),
           "ageing": res.ageing, "life_multiplier": res.life_multiplier, "J_star": res.lower_bound,
           "error": None}
    return row, res


def _fig3_case(q_life: float) -> dict[str, Any]:
    """One Fig. 3 solve (module docstring): its row, an error reported in it."""
    from controllers import solve_optimal
    from controllers.optimal import OptimalControlError
    from ema_env.config import make_config

    from .evaluation.optimum import episode_start
    from .pareto_ageing import fig3_episode

    sc = fig3_episode()
    cfg = make_config(**sc.env_kwargs, thermal_model="abs", Q1=0.0, Q_life=q_life)
    ref, z0 = episode_start(cfg, sc.seed)
    row = {"thermal_model": "abs", "d0": float(z0[5]), "Q_life": q_life, "life_budget": None, "life_multiplier": None,
           "problem": f"Fig. 3, Q_life = {q_life:g}", "N": cfg.episode_steps, "error": None}
    t0 = time.process_time()
    try:
        res = solve_optimal(cfg, reference=ref, z0=z0)
    except OptimalControlError as exc:  # reported, not hidden: the goal is missed
        return {**row, "cpu_seconds": time.process_time() - t0, "gap": None, "solves": None, "n_groups": None,
                "ageing": None, "J_star": None, "horizon": None, "error": str(exc)[:300]}
    return {**row, "cpu_seconds": time.process_time() - t0, "gap": res.gap, "solves": len(res.history),
            "n_groups": res.n_groups, "ageing": res.ageing, "J_star": res.lower_bound, "horizon": res.horizon}


def bench_ageing(quick: bool = False) -> dict[str, Any]:
    """The cases of the module docstring (``quick``: the cold winding only, no Fig. 3)."""
    import resource

    from controllers.optimal import OptimalControlError

    from .pareto_ageing import DEFAULT_Q_LIFE_GRIDS

    rows: list[dict[str, Any]] = []
    for thermal in ("linear", "abs"):
        for d0 in (0.0,) if quick else (0.0, 20.0):
            free = None
            for q in AGEING_CASES:
                row, res = _case(thermal, d0, q_life=q)
                rows.append({**row, "problem": f"Q_life = {q:g}"})
                if q == 0.0:
                    free = res.ageing
            for frac in BUDGET_FRACTIONS:
                budget = frac * free
                try:
                    row, _ = _case(thermal, d0, budget=budget)
                except (OptimalControlError, ValueError) as exc:  # reported, not hidden: the goal is missed
                    row = {"thermal_model": thermal, "d0": d0, "Q_life": 0.0, "life_budget": budget,
                           "cpu_seconds": None, "gap": None, "solves": None, "n_groups": None, "ageing": None,
                           "life_multiplier": None, "J_star": None, "error": str(exc)[:300]}
                rows.append({**row, "problem": f"budget {frac:g} × free ageing"})
    fig3 = [] if quick else [_fig3_case(q) for q in DEFAULT_Q_LIFE_GRIDS["fig3"]]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB → GiB
    rows += fig3
    done = [r for r in rows if r["error"] is None]
    budget_rows = [r for r in done if r["life_budget"] is not None]
    cost_rows = [r for r in done if r["life_budget"] is None and not r["problem"].startswith("Fig. 3")]
    ratios = {"cpu_seconds_max_in_cost": max(r["cpu_seconds"] for r in cost_rows),
              "cpu_seconds_max_budget": max((r["cpu_seconds"] for r in budget_rows), default=float("inf")),
              "gap_max": max(r["gap"] for r in done),
              "cases_failed": float(len(rows) - len(done))}
    goals = {"cpu_seconds_max_in_cost": SECONDS_GOAL, "cpu_seconds_max_budget": SECONDS_GOAL, "gap_max": 1e-3,
             "cases_failed": 0.0}
    if fig3:
        ratios.update(fig3_cpu_seconds_max=max(r["cpu_seconds"] for r in fig3), fig3_process_peak_GB=peak)
        goals.update(fig3_cpu_seconds_max=FIG3_SECONDS_GOAL, fig3_process_peak_GB=FIG3_GB_GOAL)
    return {"episode": {**_EPISODE, "seed": _SEED}, "cases": rows, "ratios": ratios, "goals": goals,
            "lower_is_better": tuple(ratios)}


def print_ageing(res: dict[str, Any]) -> None:
    """One line per case."""
    for r in res["cases"]:
        head = f"  {r['thermal_model']:6s} d0 = {r['d0']:4.0f} K  {r['problem']:28s}"
        if r["error"] is not None:
            print(f"{head} failed: {r['error'][:120]}")
            continue
        mu = "" if r["life_multiplier"] is None else f"  mu {r['life_multiplier']:.3g}"
        print(f"{head} {r['cpu_seconds']:6.2f} CPU s  gap {r['gap']:.2e}  {r['solves']} solve(s){mu}")
