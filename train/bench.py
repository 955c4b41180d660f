"""``ema-degradation bench``: performance benchmarks, each a ratio against a baseline timed in the
same run on the same machine (absolute rates on shared 2-core machines drift; ratios less so).

- ``bench env``: single-env ``step()`` throughput of ``EMADegradation-v0`` (linear and ``abs``)
  against Gymnasium's ``Pendulum-v1`` (goals ≥ 1.0 and ≥ 0.5); the native vector env at 1024
  sub-environments against the single env (goal ≥ 100×); and the native vector env against
  ``gymnasium.vector.SyncVectorEnv`` of the same id at 64 sub-environments.
- ``bench lqt``: the exact finite-horizon LQT design at N = 300000 against a straightforward
  per-stage numpy recursion (goal ≥ 10× and < 1 s), gains compared to 1e-9.
- ``bench all``: both.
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

__all__ = ["BENCHMARKS", "bench_env", "bench_lqt", "print_report", "run_benchmarks"]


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
        "vector64_env_steps_per_s": _vector_env_run(gym.make_vec("EMADegradation-v0", num_envs=64, **vec), vsteps),
        "sync64_env_steps_per_s": _vector_env_run(
            gym.make_vec("EMADegradation-v0", num_envs=64, vectorization_mode="sync"), max(20, vsteps // 10)
        ),
    }
    res: dict[str, Any] = dict(_interleaved_best(runs, reps))
    res["ratios"] = {
        "linear_vs_pendulum": res["ema_linear_steps_per_s"] / res["pendulum_steps_per_s"],
        "abs_vs_pendulum": res["ema_abs_steps_per_s"] / res["pendulum_steps_per_s"],
        "vector1024_vs_single": res["vector1024_env_steps_per_s"] / res["ema_linear_steps_per_s"],
        "vector64_vs_sync64": res["vector64_env_steps_per_s"] / res["sync64_env_steps_per_s"],
    }
    res["goals"] = {
        "linear_vs_pendulum": 1.0,
        "abs_vs_pendulum": 0.5,
        "vector1024_vs_single": 100.0,
        "vector64_vs_sync64": None,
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


BENCHMARKS = ("env", "lqt", "all")


def run_benchmarks(which: str, quick: bool = False) -> dict[str, Any]:
    """Run the benchmark(s) ``which`` (:data:`BENCHMARKS`), printing each report; returns them all
    with the machine they ran on."""
    report: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": os.cpu_count()},
    }
    if which in ("env", "all"):
        report["env"] = bench_env(quick=quick)
        print_report("env step throughput (steps/s)", report["env"])
    if which in ("lqt", "all"):
        report["lqt"] = bench_lqt(quick=quick)
        print_report("exact LQT design, N = 300000", report["lqt"])
    return report
