"""``ema-degradation bench``: performance benchmarks, each a ratio against a baseline timed in the
same run on the same machine (absolute rates on shared 2-core machines drift; ratios less so).

- ``bench env``: single-env ``step()`` throughput of ``EMADegradation-v0`` (linear and ``abs``)
  against Gymnasium's ``Pendulum-v1`` (goals ≥ 1.0 and ≥ 0.5); the native vector env at 1024
  sub-environments against the single env (goal ≥ 100×); and the native vector env against
  ``gymnasium.vector.SyncVectorEnv`` of the same id at 64 sub-environments; and the observation
  options (noisy outputs with process noise, ``observation="output"``) against the full-state
  observation, single and at 1024 sub-environments (goal: < 20 % more per step); the batched
  simulator's compiled step against the numpy arithmetic it replaced (:class:`_NumpyRows`, the same
  buffers) at 1 and 1024 rows (goal ≥ 1), and the vector env at 1024 sub-environments against
  10 M env-steps/s (goal ≥ 1).
- ``bench lqt``: the exact finite-horizon LQT design at N = 300000 against a straightforward
  per-stage numpy recursion (goal ≥ 10× and < 1 s), gains compared to 1e-9.
- ``bench optimal``: the certified optimum of the ``abs`` model (:func:`controllers.solve_optimal`,
  gap 1e-3): wall time, gap and peak memory on the 20 held-out episodes (N = 3000; goals < 5 s and
  < 2 GB), the paper's Fig. 2 (N = 30000; < 60 s) and Fig. 3 (N = 300000; < 10 min and < 12 GB),
  each paper case in a fresh process (its peak RSS); and the exact LQT's and the paper recursion's
  cost over the optimum on the same episodes.
- ``bench ageing``: the certified optimum with the insulation ageing in the cost and its budget
  form, both thermal models, in CPU seconds (:mod:`train.bench_ageing`; goals ≤ 10 s, gap ≤ 1e-3).
- ``bench mpc``: the receding-horizon MPC (:class:`controllers.MPCController`, defaults: the
  Riccati active-set solver) on the held-out episodes of the ``abs`` model at ``Q1 = 1e8``: step
  time (median, 99th percentile; goals ≤ 0.1 ms and ≤ 1 ms) and ``J / J*`` (goals: mean ≤ 1.002,
  max ≤ 1.01), against the OSQP path (``solver="osqp"``) on the same episodes in the same run
  (``baseline_osqp``: its times, its ``J / J*`` and the ratios), and the horizon study.
- ``bench sweep``: a grid of 8 tiny training runs (PPO, 4096 steps each) through ``ema-degradation
  sweep`` on a local Ray with 2 CPUs, Ray's start included, against the same 8 ``train`` commands
  run two at a time by hand (a pool of 2 subprocesses); goal ≤ 1.3× the by-hand wall time.
- ``bench ars``: one ARS iteration's candidate evaluation (16 candidates, ``ars.yml``'s env,
  common episodes) by :class:`train.rl.batched_ars.BatchedARS` (one candidate per row of a
  16-row env) against sb3-contrib's ``ARS`` (candidates one after the other on one env), the
  same candidates and episodes; goal ≥ 5×, and the same returns (float32).
- ``bench compare``: the main job's wall time by phase (imports, configurations, agents loaded,
  rollouts by policy family, optima, plots, writing) in a fresh process with empty optimum and
  numba caches (a fresh clone's first run), again with the kernels compiled, against the same
  scenarios stepped with the zero policy alone (the env's own floor), and its peak memory
  (:mod:`train.bench_compare`; ``--quick``: ``compare --quick``, goal ≤ 20 s; full: goals ≤ 90 s
  and ≤ 1.5 GB; ``--horizon N`` caps the episodes, ``--workers N`` is compare's, default every core).
- ``bench all``: every benchmark (``sweep`` and ``compare`` too).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import ema_env  # noqa: F401  (registers the id)
from controllers.bench import bench_lqt_design
from ema_env.config import make_config

__all__ = ["BENCHMARKS", "bench_env", "bench_lqt", "bench_optimal", "bench_mpc", "bench_ars", "bench_sweep",
           "print_report", "run_benchmarks"]


def _interleaved_best(runs: dict[str, Callable[[], int]], repeats: int) -> dict[str, float]:
    """Best rate (units per second) of each run over ``repeats`` rounds, the runs interleaved
    within each round so that a slow spell of the shared machine hits all of them alike."""
    best = {name: 0.0 for name in runs}
    with tqdm(total=repeats * len(runs), desc="bench env", unit="run", leave=False) as bar:
        for _ in range(repeats):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                n = fn()
                best[name] = max(best[name], n / (time.perf_counter() - t0))
                bar.update(1)
    return best


def _single_env_run(make: Callable[[], Any], steps: int, seed: int = 0) -> Callable[[], int]:
    env = make()
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]

    def run() -> int:
        env.reset(seed=seed)
        for i in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[i % 1000])
            if terminated or truncated:
                env.reset()
        return steps

    return run


def _vector_env_run(venv: Any, steps: int, seed: int = 0) -> Callable[[], int]:
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(16, venv.num_envs, 1)).astype(np.float32)

    def run() -> int:
        for i in range(steps):
            venv.step(actions[i % 16])
        return steps * venv.num_envs

    return run


class _NumpyRows:
    """The batched step as numpy computed it before the compiled kernel (``EMAModel.step_stacked``,
    ``stage_utility``, the envelope test, the next reference window, the step's output arrays): the
    baseline of ``bench env``'s compiled step, on the buffers of a :class:`BatchedEMA` (no noise,
    no inactive rows, no terminal cost)."""

    def __init__(self, core: Any) -> None:
        self.core = core
        cfg = core.config
        self.bound = cfg.envelope.copy()
        self.m = float(self.bound.min())
        self.cols = np.arange(cfg.preview_steps + 1)

    def step(self, a: np.ndarray) -> dict[str, Any]:
        from ema_env.cost import stage_utility

        c = self.core
        w, nxt = c._w, c._w_next
        clipped = np.abs(a) > 1.0
        u = np.minimum(np.maximum(a, -1.0), 1.0) * c.config.action_limit
        r_k = w[:, 6].copy()
        w[:, 6] = u
        c.model.step_stacked(w[:, :7], out=nxt[:, :6])
        z, zn = w[:, :6], nxt[:, :6]
        U, e, ui, de, dd, age = stage_utility(c.weights, c.model, z, u, r_k, zn)
        c.k += 1
        nxt[:, 6 : 6 + self.cols.size] = c._refs_t.ravel()[(c.k * c.n + c._ref_base)[:, None] + self.cols * c.n]
        c._w, c._w_next = nxt, w
        terminated = np.zeros(c.n, dtype=bool)
        if not (zn.max() <= self.m and -zn.min() <= self.m):
            terminated = ~(np.abs(zn) <= self.bound).all(axis=1)
        truncated = c.k >= c.N
        c.done |= terminated | truncated
        return {"reward": -U, "terminated": terminated, "truncated": truncated, "state": zn.copy(order="K"),
                "utility": U, "tracking_cost": e, "input_cost": ui, "degradation_cost": de, "delta_d": dd,
                "ageing": age, "ageing_cost": c.weights.Q_life * age, "reference": r_k, "u": u, "action_clipped": clipped, "step": c.k.copy()}


def _batched_run(n: int, steps: int, numpy_path: bool, seed: int = 0) -> Callable[[], int]:
    """``steps`` samples of a :class:`BatchedEMA` of ``n`` rows: its (compiled) ``step``, or the
    numpy baseline :class:`_NumpyRows` on the same buffers."""
    from ema_env.batched import BatchedEMA

    core = BatchedEMA(make_config(episode_steps=steps), n)
    for i in range(n):
        core.seed(i, seed + i)
        core.reset_env(i)
    stepper = _NumpyRows(core) if numpy_path else core
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(16, n))

    def run() -> int:
        core.k[:] = 0  # (the episode again from its first sample's step; no new draws in the timing)
        core.done[:] = False
        for i in range(steps):
            stepper.step(actions[i % 16])
        return steps * n

    return run


#: The observation options of ``bench env``: noisy outputs (default sensors and noise) and process
#: noise on the plant input and the winding.
NOISY_OUTPUT = {"observation": "output", "process_noise": 0.01, "temperature_noise": 1e-4}


def bench_env(quick: bool = False) -> dict[str, Any]:
    """Measure the env throughputs and their ratios (see module docstring)."""
    steps = 4_000 if quick else 20_000
    reps = 3 if quick else 7
    vsteps = 100 if quick else 500
    vec = {"vectorization_mode": "vector_entry_point"}
    runs = {
        "pendulum_steps_per_s": _single_env_run(lambda: gym.make("Pendulum-v1"), steps),
        "ema_linear_steps_per_s": _single_env_run(lambda: gym.make("EMADegradation-v0"), steps),
        "ema_abs_steps_per_s": _single_env_run(
            lambda: gym.make("EMADegradation-v0", thermal_model="abs"), steps
        ),
        "vector1024_env_steps_per_s": _vector_env_run(
            gym.make_vec("EMADegradation-v0", num_envs=1024, **vec), vsteps
        ),
        "vector1024_abs_env_steps_per_s": _vector_env_run(
            gym.make_vec("EMADegradation-v0", num_envs=1024, thermal_model="abs", **vec), max(10, vsteps // 10)
        ),
        "ema_output_steps_per_s": _single_env_run(lambda: gym.make("EMADegradation-v0", **NOISY_OUTPUT), steps),
        "vector1024_output_env_steps_per_s": _vector_env_run(
            gym.make_vec("EMADegradation-v0", num_envs=1024, **NOISY_OUTPUT, **vec), vsteps
        ),
        "vector64_env_steps_per_s": _vector_env_run(gym.make_vec("EMADegradation-v0", num_envs=64, **vec), vsteps),
        "sync64_env_steps_per_s": _vector_env_run(
            gym.make_vec("EMADegradation-v0", num_envs=64, vectorization_mode="sync"), max(20, vsteps // 10)
        ),
        "vector1_env_steps_per_s": _vector_env_run(gym.make_vec("EMADegradation-v0", num_envs=1, **vec), steps // 4),
        # the simulator's step (compiled) against the numpy arithmetic it replaced, same buffers
        "batched1024_compiled_steps_per_s": _batched_run(1024, vsteps, numpy_path=False),
        "batched1024_numpy_steps_per_s": _batched_run(1024, vsteps, numpy_path=True),
        "batched1_compiled_steps_per_s": _batched_run(1, steps // 4, numpy_path=False),
        "batched1_numpy_steps_per_s": _batched_run(1, steps // 4, numpy_path=True),
    }
    res: dict[str, Any] = dict(_interleaved_best(runs, reps))
    res["ratios"] = {
        "linear_vs_pendulum": res["ema_linear_steps_per_s"] / res["pendulum_steps_per_s"],
        "abs_vs_pendulum": res["ema_abs_steps_per_s"] / res["pendulum_steps_per_s"],
        "vector1024_vs_single": res["vector1024_env_steps_per_s"] / res["ema_linear_steps_per_s"],
        "vector64_vs_sync64": res["vector64_env_steps_per_s"] / res["sync64_env_steps_per_s"],
        "output_vs_state_single": res["ema_output_steps_per_s"] / res["ema_linear_steps_per_s"],
        "output_vs_state_vector1024": res["vector1024_output_env_steps_per_s"] / res["vector1024_env_steps_per_s"],
        "compiled_vs_numpy_batched1024": res["batched1024_compiled_steps_per_s"] / res["batched1024_numpy_steps_per_s"],
        "compiled_vs_numpy_batched1": res["batched1_compiled_steps_per_s"] / res["batched1_numpy_steps_per_s"],
        "vector1024_vs_10M_per_s": res["vector1024_env_steps_per_s"] / 1e7,  # the absolute goal: 10 M env-steps/s
    }
    res["goals"] = {
        "linear_vs_pendulum": 1.0,
        "abs_vs_pendulum": 0.5,
        "vector1024_vs_single": 100.0,
        "vector64_vs_sync64": None,
        "output_vs_state_single": 1 / 1.2,  # observation options add < 20 % to a step
        "output_vs_state_vector1024": 1 / 1.2,
        "compiled_vs_numpy_batched1024": 1.0,  # never slower than the numpy step it replaced
        "compiled_vs_numpy_batched1": 1.0,
        "vector1024_vs_10M_per_s": 1.0,
    }
    return res


def bench_lqt(quick: bool = False) -> dict[str, Any]:
    """Exact finite-horizon LQT design at N = 300000 against a per-stage numpy recursion."""
    return bench_lqt_design(quick=quick)


def print_report(title: str, res: dict[str, Any]) -> None:
    print(f"\n== {title} ==")
    for key, value in res.items():
        if key in ("ratios", "goals", "lower_is_better"):
            continue
        if isinstance(value, float):
            print(f"  {key:36s} {value:14,.1f}" if value > 100 else f"  {key:36s} {value:14.4g}")
        else:
            print(f"  {key:36s} {value}")
    goals = res.get("goals", {})
    for key, ratio in res.get("ratios", {}).items():
        goal = goals.get(key)
        if goal is None:
            verdict = "(reported)"
        elif key in res.get("lower_is_better", ()):
            verdict = "MET" if ratio <= goal else "MISSED"
            verdict = f"goal <= {goal:g}: {verdict}"
        else:
            verdict = f"goal >= {goal:g}: " + ("MET" if ratio >= goal else "MISSED")
        print(f"  ratio {key:30s} {ratio:10.4g}   {verdict}")


BENCHMARKS = ("env", "lqt", "optimal", "ageing", "mpc", "ars", "sweep", "compare", "all")


def _optimal_cases(cases: list[tuple[str, dict[str, Any], int]], gap_tol: float = 1e-3) -> list[dict[str, Any]]:
    """Solve each case's optimum (in this process) and run the exact LQT and the paper recursion on
    it through the rollout engine; the process's peak RSS is reported with each row."""
    import resource

    from controllers import solve_optimal

    from .evaluation.optimum import episode_start
    from .evaluation.policies import make_policies
    from .evaluation.protocol import evaluate, scenario_configs
    from .evaluation.scenarios import Scenario

    t0 = time.perf_counter()  # warm-up: the compiled kernels and the quadrature, once per process
    warm = make_config(thermal_model="abs", episode_steps=20)
    solve_optimal(warm, *episode_start(warm, 0))
    warm_up = time.perf_counter() - t0
    rows = []
    for name, kw, seed in cases:
        cfg = scenario_configs([Scenario(name, "bench", kw, seed)])[0]
        ref, z0 = episode_start(cfg, seed)
        t0 = time.perf_counter()
        res = solve_optimal(cfg, reference=ref, z0=z0, gap_tol=gap_tol)
        seconds = time.perf_counter() - t0
        costs = {r["policy"]: r["J"] for r in evaluate([Scenario(name, "bench", kw, seed)],
                                                         make_policies(["exact", "paper"]), optimum=False)["rows"]}
        rows.append({
            "case": name, "N": cfg.episode_steps, "Q1": float(cfg.weights.Q1[0, 0]), "seconds": seconds,
            "lower_bound": res.lower_bound, "upper_bound": res.upper_bound, "gap": res.gap,
            "solves": len(res.history), "n_groups": res.n_groups, "max_groups_per_sample": res.panels,
            "n_variables": res.stats.n_variables, "ipm_iterations": res.stats.iterations,
            "exact_lqt_over_optimum": costs["exact"] / res.lower_bound,
            "paper_over_optimum": costs["paper"] / res.lower_bound,
        })
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB → GiB
    for row in rows:
        row.update(process_peak_rss_GB=peak, process_warm_up_seconds=warm_up)
    return rows


def _in_fresh_process(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a new (spawned) interpreter: its ``ru_maxrss`` is this call's peak."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(fn, *args).result()


def _abs(scenarios: list[Any], horizon: int | None = None) -> list[tuple[str, dict[str, Any], int]]:
    out = []
    for s in scenarios:
        kw = {**s.env_kwargs, "thermal_model": "abs"}
        if horizon is not None:
            kw["episode_steps"] = min(horizon, kw["episode_steps"])
        out.append((s.name if horizon is None else f"{s.name}_N={kw['episode_steps']}", kw, s.seed))
    return out


def bench_optimal(quick: bool = False) -> dict[str, Any]:
    """The certified optimum on the ``abs`` model (module docstring; ``quick``: two held-out
    episodes and Fig. 2 at ``Q1 = 1e8`` truncated to N = 10000)."""
    from .evaluation.scenarios import heldout_scenarios, paper_scenarios

    held = _abs(heldout_scenarios())
    if quick:
        groups = [[held[0], held[15]], _abs(paper_scenarios(2)[1:2], horizon=10_000)]
    else:
        groups = [held] + [_abs([s]) for s in paper_scenarios(2) + paper_scenarios(3)]
    rows: list[dict[str, Any]] = []
    with tqdm(total=len(groups), desc="bench optimal", unit="process", leave=False) as bar:
        for g in groups:
            rows += _in_fresh_process(_optimal_cases, g)
            bar.update(1)
    held_rows = [r for r in rows if r["case"].startswith("heldout")]
    fig2 = [r for r in rows if r["case"].startswith("fig2")]
    fig3 = [r for r in rows if r["case"].startswith("fig3")]
    ratios = {"heldout_seconds_max": max(r["seconds"] for r in held_rows),
              "heldout_peak_GB": max(r["process_peak_rss_GB"] for r in held_rows),
              "gap_max": max(r["gap"] for r in rows), "fig2_seconds_max": max(r["seconds"] for r in fig2)}
    goals = {"heldout_seconds_max": 5.0, "heldout_peak_GB": 2.0, "gap_max": 1e-3, "fig2_seconds_max": 60.0}
    if fig3:
        ratios.update(fig3_seconds_max=max(r["seconds"] for r in fig3),
                      fig3_peak_GB=max(r["process_peak_rss_GB"] for r in fig3))
        goals.update(fig3_seconds_max=600.0, fig3_peak_GB=12.0)
    return {"cases": rows, "ratios": ratios, "goals": goals, "lower_is_better": tuple(ratios)}


def _mpc_run(kw: dict[str, Any], seed: int, mpc_kwargs: dict[str, Any]) -> tuple[float, dict[str, np.ndarray]]:
    """``J`` of the MPC on one episode (the rollout engine) and its per-step times."""
    from .evaluation.policies import MPCRows
    from .evaluation.protocol import scenario_configs
    from .evaluation.rollout import simulate
    from .evaluation.scenarios import Scenario

    cfg = scenario_configs([Scenario("mpc", "bench", kw, seed)])[0]
    rows = MPCRows(cfg, **mpc_kwargs)
    ep = simulate(cfg, seed, [rows])[0]
    return ep.J, rows.controller.step_times()


def bench_mpc(quick: bool = False) -> dict[str, Any]:
    """The MPC on held-out episodes of the ``abs`` model at ``Q1 = 1e8`` (module docstring; full:
    all 20 at the defaults, H ∈ {10, 25, 50, 100} on 4 of them; ``quick``: 2 episodes, H ∈ {25,
    50} on one)."""
    from controllers.mpc import DEFAULT_HORIZON

    from .evaluation.optimum import certified_optimum, episode_start
    from .evaluation.protocol import scenario_configs
    from .evaluation.scenarios import Scenario, heldout_scenarios

    held = _abs(heldout_scenarios())
    main = [held[0], held[15]] if quick else held
    study = [held[15]] if quick else [held[0], held[1], held[10], held[15]]
    horizons = (25, DEFAULT_HORIZON) if quick else (10, 25, DEFAULT_HORIZON, 100)
    J_star = {}
    for name, kw, seed in {c[0]: c for c in main + study}.values():
        cfg = scenario_configs([Scenario(name, "bench", kw, seed)])[0]
        J_star[name] = certified_optimum(cfg, *episode_start(cfg, seed)).J_star
    records: dict[tuple[str, int], tuple[float, dict[str, np.ndarray]]] = {}
    todo = [(c, DEFAULT_HORIZON) for c in main] + [(c, H) for H in horizons for c in study if H != DEFAULT_HORIZON
                                                   or c not in main]
    for (name, kw, seed), H in tqdm(todo, desc="bench mpc", unit="episode", leave=False):
        records[name, H] = _mpc_run(kw, seed, {"horizon": H})
    base = {c[0]: _mpc_run(c[1], c[2], {"horizon": DEFAULT_HORIZON, "solver": "osqp"})
            for c in tqdm(main, desc="bench mpc (osqp)", unit="episode", leave=False)}
    bt = np.concatenate([base[c[0]][1]["wall"] for c in main]) * 1e3
    base_ratio = {c[0]: base[c[0]][0] / J_star[c[0]] for c in main}
    main_times = {k: np.concatenate([records[c[0], DEFAULT_HORIZON][1][k] for c in main]) for k in ("wall", "cpu",
                                                                                                    "iterations")}
    ratio_ep = {c[0]: records[c[0], DEFAULT_HORIZON][0] / J_star[c[0]] for c in main}
    study_rows = []
    for H in horizons:
        rs = [records[c[0], H][0] / J_star[c[0]] for c in study]
        tt = np.concatenate([records[c[0], H][1]["wall"] for c in study]) * 1e3
        study_rows.append({"H": H, "J_over_optimum_mean": float(np.mean(rs)), "J_over_optimum_max": float(np.max(rs)),
                           "step_ms_median": float(np.median(tt)), "step_ms_p99": float(np.percentile(tt, 99))})
    t, c = main_times["wall"] * 1e3, main_times["cpu"] * 1e3
    ratios = {"step_ms_median": float(np.median(t)), "step_ms_p99": float(np.percentile(t, 99)),
              "J_over_optimum_mean": float(np.mean(list(ratio_ep.values()))),
              "J_over_optimum_max": float(max(ratio_ep.values()))}
    fallback = sum(int(records[c[0], DEFAULT_HORIZON][1]["osqp_fallback_steps"]) for c in main)
    baseline = {"step_ms_median": float(np.median(bt)), "step_ms_p99": float(np.percentile(bt, 99)),
                "J_over_optimum_mean": float(np.mean(list(base_ratio.values()))),
                "J_over_optimum_max": float(max(base_ratio.values())),
                "speedup_median": float(np.median(bt) / np.median(t)),
                "speedup_p99": float(np.percentile(bt, 99) / np.percentile(t, 99)),
                "J_ratio_to_osqp_mean": float(np.mean([ratio_ep[k] / base_ratio[k] for k in base_ratio]))}
    return {
        "horizon": DEFAULT_HORIZON, "J_over_optimum": ratio_ep,
        "J_over_optimum_mean": float(np.mean(list(ratio_ep.values()))),
        "step_ms_max": float(t.max()), "cpu_step_ms_median": float(np.median(c)),
        "cpu_step_ms_p99": float(np.percentile(c, 99)),
        "osqp_iterations_median": float(np.median(main_times["iterations"])),
        "osqp_iterations_max": int(main_times["iterations"].max()), "steps": int(t.size),
        "osqp_fallback_steps": int(fallback), "baseline_osqp": baseline,
        "horizon_study": study_rows, "ratios": ratios,
        "goals": {"step_ms_median": 0.1, "step_ms_p99": 1.0, "J_over_optimum_mean": 1.002, "J_over_optimum_max": 1.01},
        "lower_is_better": ("step_ms_median", "step_ms_p99", "J_over_optimum_mean", "J_over_optimum_max"),
    }


def bench_sweep(quick: bool = False) -> dict[str, Any]:
    """Wall time of a grid of tiny runs through :func:`train.sweep.run_sweep` on a local Ray (2
    CPUs) against the same ``train`` commands, two at a time, by hand (module docstring)."""
    import subprocess
    import sys
    import tempfile
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    from .sweep import SweepSpec, expand, run_sweep

    seeds = list(range(4 if quick else 8))
    spec = SweepSpec(algos=["ppo"], seeds=seeds, env_kwargs={"episode_steps": 200},
                     eval_env_kwargs={"episode_steps": 200}, hyperparams={"n_steps": 128, "batch_size": 128},
                     timesteps=4096, eval_freq=2048, eval_episodes=2, test_episodes=2, checkpoint_freq=2048)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory(prefix="ema-bench-sweep-") as tmp:
        runs = expand(spec)

        def by_hand(run: Any) -> int:
            cmd = [sys.executable, "-m", "train", *run.train_args, "-o", str(Path(tmp) / "hand" / run.name)]
            return subprocess.run(cmd, env=env, capture_output=True, check=False).returncode

        t0 = time.perf_counter()
        with ThreadPoolExecutor(2) as pool:
            codes = list(pool.map(by_hand, runs))
        hand = time.perf_counter() - t0
        if any(codes):
            raise RuntimeError(f"bench sweep: a by-hand run failed (exit codes {codes})")
        t0 = time.perf_counter()
        run_sweep(spec, Path(tmp) / "sweep", num_cpus=2, report_suite=None, command="ema-degradation bench sweep",
                  log=lambda msg: None)
        ray_wall = time.perf_counter() - t0
    return {"runs": len(runs), "timesteps_per_run": spec.timesteps, "by_hand_2_at_a_time_s": hand,
            "sweep_local_ray_2cpus_s": ray_wall, "ratios": {"sweep_over_by_hand": ray_wall / hand},
            "goals": {"sweep_over_by_hand": 1.3}, "lower_is_better": ("sweep_over_by_hand",)}


def _ars_candidates(cls: type, n_envs: int, weights: Any, env_kwargs: dict[str, Any]) -> Callable[[], Any]:
    """A call evaluating ``weights`` (one row per candidate) with ``cls`` on an ``n_envs`` env, on
    the common episodes of one seed, normalisation frozen (both algorithms see the same)."""
    from collections import deque

    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ema_env.sb3 import make_sb3_vec_env

    from .rl.wrappers import CommonEpisodes

    class _Nothing(BaseCallback):
        def _on_step(self) -> bool:
            return True

    crn = CommonEpisodes(make_sb3_vec_env(n_envs=n_envs, seed=0, **env_kwargs), shared_rows=n_envs > 1)
    env = VecNormalize(VecMonitor(crn), norm_obs=True, norm_reward=False, training=False)
    model = cls("LinearPolicy", env, n_delta=len(weights) // 2, seed=0, device="cpu",
                policy_kwargs={"with_bias": True})
    model.ep_success_buffer = deque(maxlen=100)  # what ARS.learn sets up before evaluating
    callback = _Nothing()
    callback.init_callback(model)

    def run() -> Any:
        crn.use_seed(1_000_000_000)
        return model.evaluate_candidates(weights, callback, None).numpy()

    return run


def bench_ars(quick: bool = False) -> dict[str, Any]:
    """Candidate evaluation of one ARS iteration, in rows against one after the other (module docstring)."""
    import torch as th
    from sb3_contrib import ARS

    from .rl.batched_ars import BatchedARS
    from .rl.hyperparams import load_hyperparams

    env_kwargs = {**load_hyperparams("ars")["env_kwargs"], **({"episode_steps": 200} if quick else {})}
    n_params = make_config(**env_kwargs).observation_space().shape[0] + 1
    weights = 0.05 * th.randn(16, n_params, generator=th.Generator().manual_seed(0))
    runs = {"sequential": _ars_candidates(ARS, 1, weights, env_kwargs),
            "rows": _ars_candidates(BatchedARS, 16, weights, env_kwargs)}
    steps = 16 * env_kwargs["episode_steps"]
    best = {name: 0.0 for name in runs}
    returns: dict[str, Any] = {}
    for _ in range(1 if quick else 3):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            returns[name] = fn()
            best[name] = max(best[name], steps / (time.perf_counter() - t0))
    rel = float(np.max(np.abs(returns["rows"] - returns["sequential"]) / np.abs(returns["sequential"])))
    return {"candidates": 16, "episode_steps": env_kwargs["episode_steps"],
            "sequential_candidate_steps_per_s": best["sequential"], "rows_candidate_steps_per_s": best["rows"],
            "returns_max_rel_difference": rel,
            "ratios": {"rows_vs_sequential": best["rows"] / best["sequential"]},
            "goals": {"rows_vs_sequential": 5.0}}


def run_benchmarks(which: str, quick: bool = False, horizon: int | None = None,
                   workers: int | None = None) -> dict[str, Any]:
    """Run the benchmark(s) ``which`` (:data:`BENCHMARKS`), printing each report; returns them all
    with the machine they ran on (``horizon``, ``workers``: of ``bench compare``)."""
    report: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": os.cpu_count()},
    }
    if which in ("env", "all"):
        report["env"] = bench_env(quick=quick)
        print_report("env step throughput (steps/s)", report["env"])
    if which in ("lqt", "all"):
        report["lqt"] = bench_lqt(quick=quick)
        print_report("exact LQT design, N = 300000", report["lqt"])
    if which in ("optimal", "all"):
        report["optimal"] = bench_optimal(quick=quick)
        print_report("certified optimum, abs thermal model", {k: v for k, v in report["optimal"].items()
                                                             if k != "cases"})
        for row in report["optimal"]["cases"]:
            print(f"  {row['case']:28s} {row['seconds']:7.2f} s  gap {row['gap']:.2e}  "
                  f"exact LQT/J* {row['exact_lqt_over_optimum']:.4f}  paper/J* {row['paper_over_optimum']:.4g}  "
                  f"peak {row['process_peak_rss_GB']:.2f} GB")
    if which in ("ageing", "all"):
        from .bench_ageing import bench_ageing, print_ageing

        report["ageing"] = bench_ageing(quick=quick)
        print_report("certified optimum with the ageing in the cost (CPU s)",
                     {k: v for k, v in report["ageing"].items() if k not in ("cases", "episode")})
        print_ageing(report["ageing"])
    if which in ("mpc", "all"):
        report["mpc"] = bench_mpc(quick=quick)
        print_report("MPC on the abs model, Q1 = 1e8", {k: v for k, v in report["mpc"].items()
                                                        if k not in ("J_over_optimum", "horizon_study", "baseline_osqp")})
        print_report("  the OSQP path on the same episodes (same run)", report["mpc"]["baseline_osqp"])
        for row in report["mpc"]["horizon_study"]:
            print(f"  H = {row['H']:3d}: J/J* mean {row['J_over_optimum_mean']:.4f} max {row['J_over_optimum_max']:.4f}"
                  f", step median {row['step_ms_median']:.2f} ms, p99 {row['step_ms_p99']:.2f} ms")
    if which in ("ars", "all"):
        report["ars"] = bench_ars(quick=quick)
        print_report("ARS candidates in rows against one after the other (candidate steps/s)", report["ars"])
    if which in ("sweep", "all"):
        report["sweep"] = bench_sweep(quick=quick)
        print_report("sweep on a local Ray against two runs at a time by hand (s)", report["sweep"])
    if which in ("compare", "all"):
        from .bench_compare import bench_compare, print_compare

        report["compare"] = bench_compare(quick=quick, horizon=horizon, workers=workers)
        print_report("compare: wall time by phase, against the zero policy alone",
                     {k: v for k, v in report["compare"].items()
                      if k in ("ratios", "goals", "lower_is_better", "suite", "horizon", "workers", "wall_s")})
        print_compare(report["compare"])
    return report
