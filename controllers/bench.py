"""Benchmark of the exact finite-horizon LQT design (``ema-degradation bench lqt``).

The paper's Fig. 3 horizon ``N = 300000`` with a constant 1-rad reference: gains ``K_k`` and
feed-forward ``f_k`` from the compiled recursions of :mod:`controllers.exact`, against a
straightforward per-stage numpy recursion of the same equations in the same run; the two must
give the same gains and feed-forward to 1e-9 relative.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ema_env.cost import make_weights
from ema_env.model import EMAModel

from .exact import lq_design
from .problem import augmented_lq, tracking_terms

__all__ = ["numpy_reference_design", "bench_lqt_design", "bench_optimal", "bench_mpc"]


def numpy_reference_design(lq, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same backward recursions (see :mod:`controllers.exact`), one numpy call per operation
    per stage: the straightforward implementation the compiled one is measured against."""
    q, _, v_N, _ = tracking_terms(lq, reference)
    N = q.shape[0]
    A, B, Qz, Nzu, Ru = lq.A, lq.B, lq.Qz, lq.Nzu, lq.Ru
    n, m = B.shape
    K = np.empty((N, m, n))
    f = np.empty((N, m))
    P = lq.P_N.copy()
    v = v_N.copy()
    for k in range(N - 1, -1, -1):
        M = Ru + B.T @ P @ B
        G = A.T @ P @ B + Nzu
        Kk = np.linalg.solve(M, G.T)
        f[k] = np.linalg.solve(M, B.T @ v)
        K[k] = Kk
        v = q[k] + (A - B @ Kk).T @ v
        P = Qz + A.T @ P @ A - G @ Kk
        P = 0.5 * (P + P.T)
    return K, f


def bench_lqt_design(quick: bool = False, N: int | None = None, repeats: int = 3) -> dict[str, Any]:
    """Time both designs at horizon ``N`` (default 300000; ``quick``: 30000) and compare them."""
    if N is None:
        N = 30_000 if quick else 300_000
    model = EMAModel()
    weights = make_weights("track", Q1=1e8)
    lq = augmented_lq(model, weights)
    r = np.ones(N + 1)
    t0 = time.perf_counter()
    lq_design(lq, r[:3])  # first call: loads (or compiles and caches) the kernels
    first_call = time.perf_counter() - t0
    fast = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        design = lq_design(lq, r)
        fast.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    K_np, f_np = numpy_reference_design(lq, r)
    slow = time.perf_counter() - t0
    dK = float(np.max(np.abs(design.K - K_np)) / np.max(np.abs(K_np)))
    df = float(np.max(np.abs(design.f - f_np)) / max(np.max(np.abs(f_np)), 1e-300))
    n, m = lq.B.shape
    out_bytes = design.K.nbytes * 2 + design.f.nbytes  # K, L = M⁻¹Bᵀ, f: O(N·n·m)
    return {
        "N": N,
        "kernel_load_or_compile_s": first_call,
        "exact_design_s": min(fast),
        "numpy_per_stage_s": slow,
        "gain_rel_diff": dK,
        "feedforward_rel_diff": df,
        "stored_bytes": out_bytes,
        "stored_bytes_per_stage": out_bytes / N,
        "ratios": {"speedup_vs_numpy": slow / min(fast), "design_seconds": min(fast),
                   "gain_rel_diff": max(dK, df)},
        "goals": {"speedup_vs_numpy": 10.0, "design_seconds": 1.0, "gain_rel_diff": 1e-9},
        "lower_is_better": ("design_seconds", "gain_rel_diff"),
    }


# ----------------------------------------------------------------------------------------------
# Certified optimum (controllers.optimal) and receding-horizon MPC (controllers.mpc) on the
# paper's physical thermal model (thermal_model="abs").

#: The held-out episodes of ``train.evaluation`` (seeds 900000 … 900019: 10 random_steps, then 5
#: square and 5 sine with amplitude/period from ``np.random.default_rng(4242)``), rebuilt here so
#: that this module does not import ``train``.
def _heldout_kwargs() -> list[tuple[str, dict[str, Any], int]]:
    rng = np.random.default_rng(4242)
    sq = [dict(amplitude=float(rng.uniform(0.3, 1.0)), period=float(rng.uniform(4.0, 20.0))) for _ in range(5)]
    si = [dict(amplitude=float(rng.uniform(0.3, 1.0)), period=float(rng.uniform(4.0, 20.0))) for _ in range(5)]
    base = dict(episode_steps=3000, initial_state="random", terminal_cost=True)
    out = []
    seed = 900_000
    for i in range(10):
        out.append((f"heldout_random_steps_{i:02d}", {**base, "reference": "random_steps"}, seed))
        seed += 1
    for kind, params in (("square", sq), ("sine", si)):
        for i, p in enumerate(params):
            kw = {**base, "reference": kind, "reference_kwargs": {k: round(v, 4) for k, v in p.items()}}
            out.append((f"heldout_{kind}_{i:02d}", kw, seed))
            seed += 1
    return out


def _paper_kwargs(figure: int, q1: float, N: int | None = None) -> dict[str, Any]:
    if figure == 2:
        kw = dict(reference="square", reference_kwargs={"amplitude": 1.0, "period": 100.0}, episode_steps=N or 30_000)
    else:
        kw = dict(reference="constant", reference_kwargs={"value": 1.0}, episode_steps=N or 300_000)
    return {**kw, "Q1": q1, "terminal_cost": True}


def _closed_loop_cost(config, design, reference, z0) -> float:
    """``J`` of an LQ design (``u = clip(−K_k z_k + f_k)``) run on ``config``'s model, as the env
    accounts it."""
    from .optimal import _cost

    N = config.episode_steps
    Z = np.empty((N + 1, 6))
    Z[0] = z0
    U = np.empty(N)
    lim = config.action_limit
    step = config.model.step
    for k in range(N):
        u = float(design.control(k, Z[k])[0])
        u = min(lim, max(-lim, u))
        U[k] = u
        Z[k + 1] = step(Z[k], u)
    return _cost(config, Z, U, reference)


def _optimal_worker(cases: list[tuple[str, dict[str, Any], int]], baselines: bool, gap_tol: float) -> list[dict]:
    """Solve each case (in this process; the caller runs it in a fresh one for its peak RSS)."""
    import resource

    import gymnasium as gym

    import ema_env  # noqa: F401

    from .exact import exact_design
    from .optimal import solve_optimal
    from .paper import paper_design

    # warm-up: loads the compiled kernels (numba cache) and the quadrature once per process
    t0 = time.perf_counter()
    w_env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=20)
    w_env.reset(seed=0)
    solve_optimal(w_env)
    warm_up = time.perf_counter() - t0
    rows = []
    for name, kw, seed in cases:
        env = gym.make("EMADegradation-v0", thermal_model="abs", **kw)
        env.reset(seed=seed)
        cfg = env.unwrapped.config
        r = np.array(env.unwrapped.reference_trajectory[:, 0])
        z0 = env.unwrapped.state
        t0 = time.perf_counter()
        res = solve_optimal(env, gap_tol=gap_tol)
        seconds = time.perf_counter() - t0
        row = {
            "case": name, "N": cfg.episode_steps, "Q1": float(cfg.weights.Q1[0, 0]),
            "seconds": seconds, "lower_bound": res.lower_bound, "upper_bound": res.upper_bound,
            "gap": res.gap, "solves": len(res.history), "n_groups": res.n_groups,
            "max_groups_per_sample": res.panels, "n_variables": res.stats.n_variables,
            "n_constraints": res.stats.n_constraints, "ipm_iterations": res.stats.iterations,
            "clarabel_solve_seconds": sum(h["solve_time"] for h in res.history),
            "setup_seconds": sum(h["setup_time"] for h in res.history),
        }
        if baselines:
            for method, design in (("exact_lqt", exact_design(cfg.model, cfg.weights, r)),
                                   ("paper", paper_design(cfg.model, cfg.weights, r))):
                row[f"{method}_over_optimum"] = _closed_loop_cost(cfg, design, r, z0) / res.lower_bound
        rows.append(row)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB → GiB
    for row in rows:
        row["process_peak_rss_GB"] = peak
        row["process_warm_up_seconds"] = warm_up
    return rows


def _in_fresh_process(fn, *args):
    """``fn(*args)`` in a new (spawned) interpreter: its ``ru_maxrss`` is this call's peak."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(fn, *args).result()


def bench_optimal(quick: bool = False, fresh_process: bool = True) -> dict[str, Any]:
    """The certified optimum of the abs model (``controllers.optimal.solve_optimal``, default
    adaptive grouping, ``gap_tol = 1e-3``): wall time, gap and peak memory per episode, and the
    exact LQT's and the paper recursion's cost over the optimum on the same episodes.

    Full: the 20 held-out episodes (N = 3000; one process), the paper's Fig. 2 (N = 30000,
    square 1 rad / 100 s, Q1 ∈ {1e2, 1e8, 1e9}) and Fig. 3 (N = 300000, constant 1 rad), each
    Fig. case in its own process (peak RSS of that process, imports included: ~0.25 GB).
    ``quick`` (< 30 s): two held-out episodes and Fig. 2 at Q1 = 1e8 truncated to N = 10000.
    """
    held = _heldout_kwargs()
    run = (lambda *a: _in_fresh_process(_optimal_worker, *a)) if fresh_process else _optimal_worker
    if quick:
        groups = [[held[0], held[15]], [("fig2_q1=1e8_N=10000", _paper_kwargs(2, 1e8, 10_000), 0)]]
    else:
        groups = [held]
        for fig in (2, 3):
            for q1 in (1e2, 1e8, 1e9):
                groups.append([(f"fig{fig}_q1={q1:.0e}", _paper_kwargs(fig, q1), 0)])
    rows: list[dict] = []
    for g in groups:
        rows += run(g, True, 1e-3)
    heldout = [r for r in rows if r["case"].startswith("heldout")]
    fig2 = [r for r in rows if r["case"].startswith("fig2")]
    fig3 = [r for r in rows if r["case"].startswith("fig3")]
    ratios: dict[str, float] = {
        "heldout_seconds_max": max(r["seconds"] for r in heldout),
        "heldout_peak_GB": max(r["process_peak_rss_GB"] for r in heldout),
        "gap_max": max(r["gap"] for r in rows),
        "fig2_seconds_max": max(r["seconds"] for r in fig2),
    }
    goals: dict[str, float] = {"heldout_seconds_max": 5.0, "heldout_peak_GB": 2.0, "gap_max": 1e-3,
                               "fig2_seconds_max": 60.0}
    if fig3:
        ratios["fig3_seconds_max"] = max(r["seconds"] for r in fig3)
        ratios["fig3_peak_GB"] = max(r["process_peak_rss_GB"] for r in fig3)
        goals.update({"fig3_seconds_max": 600.0, "fig3_peak_GB": 12.0})
    return {
        "cases": rows,
        "exact_lqt_over_optimum": {r["case"]: r["exact_lqt_over_optimum"] for r in rows},
        "paper_over_optimum": {r["case"]: r["paper_over_optimum"] for r in rows},
        "ratios": ratios,
        "goals": goals,
        "lower_is_better": tuple(ratios),
    }


def _mpc_episode(name: str, kw: dict[str, Any], seed: int, mpc_kwargs: dict[str, Any], J_star: float | None):
    """One held-out episode under :class:`controllers.mpc.MPCController` on the abs model."""
    import gymnasium as gym

    import ema_env  # noqa: F401

    from .mpc import MPCController
    from .optimal import _cost, solve_optimal

    env = gym.make("EMADegradation-v0", thermal_model="abs", **kw)
    env.reset(seed=seed)
    cfg = env.unwrapped.config
    r = np.array(env.unwrapped.reference_trajectory[:, 0])
    z0 = env.unwrapped.state
    if J_star is None:
        J_star = solve_optimal(env).lower_bound
    ctl = MPCController(cfg, **mpc_kwargs)
    ctl.reset(r)
    N = cfg.episode_steps
    Z = np.empty((N + 1, 6))
    Z[0] = z0
    U = np.empty(N)
    for k in range(N):
        U[k] = ctl.control(k, Z[k])
        Z[k + 1] = cfg.model.step(Z[k], U[k])
    J = _cost(cfg, Z, U, r)
    return J / J_star, J_star, ctl


def bench_mpc(quick: bool = False) -> dict[str, Any]:
    """The receding-horizon MPC (defaults: H = 50, abs plan, 6 groups, DARE terminal) on held-out
    episodes of the abs model at Q1 = 1e8: per-step time of ``control`` (median, 99th percentile,
    wall and thread CPU time) and ``J / J*`` with ``J*`` the certified lower bound of
    :func:`controllers.optimal.solve_optimal` (so the ratio is an upper bound of the true one);
    and the horizon study (cost vs H vs time) that picked the default H.

    Full: all 20 held-out episodes at the defaults; H ∈ {10, 25, 50, 100} on 4 of them
    (random_steps_00, _01, square_00, sine_00). ``quick`` (< 30 s): 2 episodes; H ∈ {25, 50}
    on one.
    """
    from .mpc import DEFAULT_HORIZON

    held = _heldout_kwargs()
    main = [held[0], held[15]] if quick else held
    study = [held[15]] if quick else [held[0], held[1], held[10], held[15]]
    horizons = (25, DEFAULT_HORIZON) if quick else (10, 25, DEFAULT_HORIZON, 100)
    J_star: dict[str, float] = {}
    times, cpu, ratios_ep, iters, capped = [], [], {}, [], 0
    default_runs: dict[str, tuple[float, list[float]]] = {}
    for name, kw, seed in main:
        ratio, js, ctl = _mpc_episode(name, kw, seed, {}, None)
        J_star[name] = js
        ratios_ep[name] = ratio
        default_runs[name] = (ratio, list(ctl._times))
        times += ctl._times
        cpu += ctl._cpu
        iters += ctl._iters
        capped += ctl.stats()["capped_steps"]
    t = np.array(times) * 1e3
    c = np.array(cpu) * 1e3
    horizon_study = []
    for H in horizons:
        rs, ts = [], []
        for name, kw, seed in study:
            if H == DEFAULT_HORIZON and name in default_runs:  # already run at the defaults
                rs.append(default_runs[name][0])
                ts += default_runs[name][1]
                continue
            ratio, js, ctl = _mpc_episode(name, kw, seed, {"horizon": H}, J_star.get(name))
            J_star[name] = js
            rs.append(ratio)
            ts += ctl._times
        tt = np.array(ts) * 1e3
        horizon_study.append({"H": H, "J_over_optimum_mean": float(np.mean(rs)), "J_over_optimum_max": float(np.max(rs)),
                              "step_ms_median": float(np.median(tt)), "step_ms_p99": float(np.percentile(tt, 99))})
    ratios = {
        "step_ms_median": float(np.median(t)),
        "step_ms_p99": float(np.percentile(t, 99)),
        "J_over_optimum_max": float(max(ratios_ep.values())),
    }
    return {
        "horizon": DEFAULT_HORIZON,
        "episodes": list(ratios_ep),
        "J_over_optimum": ratios_ep,
        "J_over_optimum_mean": float(np.mean(list(ratios_ep.values()))),
        "step_ms_max": float(t.max()),
        "cpu_step_ms_median": float(np.median(c)),
        "cpu_step_ms_p99": float(np.percentile(c, 99)),
        "osqp_iterations_median": float(np.median(iters)),
        "osqp_iterations_max": int(np.max(iters)),
        "capped_steps": int(capped),
        "steps": int(t.size),
        "horizon_study": horizon_study,
        "ratios": ratios,
        "goals": {"step_ms_median": 1.0, "step_ms_p99": 5.0, "J_over_optimum_max": 1.01},
        "lower_is_better": ("step_ms_median", "step_ms_p99", "J_over_optimum_max"),
    }
