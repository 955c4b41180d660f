"""``ema-degradation bench compare``: where the main job's time goes.

The suite (``compare``, or ``compare --quick``) runs in a fresh process, as a user runs it on a
fresh clone: an empty optimum cache, the shipped table of optima, and an empty numba cache of its
own (``NUMBA_CACHE_DIR``: every kernel is compiled, as on a first run; the project's own cache
folders are not touched), with the phases the command records itself in
``timing.json`` (:class:`train.evaluation.parallel.Phases`): ``imports`` (of the command line),
``configs`` (the scenarios' and agents' configurations), ``agents_loaded``, ``rollouts`` (the
policies' episodes; by policy family beside it: ``analytic`` — the LQT family and u = 0 —,
``mpc``, ``agents``), ``optima`` (waiting for ``J*``), ``rows``, ``writing``, ``plots`` and
``other`` (the rest of the process's wall time: the interpreter's start, the tables printed).
The suite then runs again with the kernels compiled (``again``: the numba cache the first run
wrote, a new empty optimum cache). The same scenarios are then stepped with the zero policy alone (``--policy zero --no-agents
--no-optimum --no-plots``: the floor of the env itself), and the suite's wall time and rollout
time are given as ratios to it. Peak memory (``peak_GB``, the goal's measure): the suite's
process's peak plus each of its workers' peaks (``total`` of
:func:`train.evaluation.parallel.peak_rss_mb`, sampled while they run: the processes run side by
side, so this bounds what they held together), beside the fullest sampled instant
(``concurrent``) and each process's own.

``--workers``: compare's (default, as compare's: every core). With one worker the rollouts'
families add up to the rollout phase; with more they are seconds of work in the workers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["QUICK_GOAL_S", "FULL_GOAL_S", "FULL_PEAK_GOAL_GB", "bench_compare"]

#: Goals of the suite's wall time on a fresh 2-core machine (s): ``compare --quick`` and ``compare``.
QUICK_GOAL_S = 20.0
FULL_GOAL_S = 90.0
#: Goal of the full suite's peak memory (GB).
FULL_PEAK_GOAL_GB = 1.5

#: The child process: the command line's imports timed, then the command; the import time and the
#: exit status written to the file named first.
_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from train.cli import main
imports = time.perf_counter() - t0
code = main(sys.argv[2:])
with open(sys.argv[1], "w") as fh:
    json.dump({"imports_s": imports, "exit": code}, fh)
sys.exit(code)
"""


def _run_compare(argv: list[str], folder: Path, cache: Path, numba_cache: Path) -> dict[str, Any]:
    """``compare <argv>`` in a fresh process writing into ``folder`` (the optimum cache ``cache``,
    numba's ``numba_cache``); its ``timing.json``, the imports' time and the process's wall time.

    Raises:
        RuntimeError: the command failed (its output in the message).
    """
    side = folder.with_suffix(".child.json")
    env = {**os.environ, "EMA_DEGRADATION_CACHE": str(cache), "NUMBA_CACHE_DIR": str(numba_cache)}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(side), "compare", *argv, "-o", str(folder),
                           "--no-progress"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"bench compare: `compare {' '.join(argv)}` failed (exit {proc.returncode}):\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    timing = json.loads((folder / "timing.json").read_text())
    child = json.loads(side.read_text())
    return {"process_wall_s": wall, "imports_s": child["imports_s"], **timing}


def _phases(run: dict[str, Any]) -> dict[str, float]:
    """The phases of a run, ``imports`` first and ``other`` (the process's wall time not in a phase) last."""
    phases = {"imports": run["imports_s"], **run["phases_s"]}
    phases["other"] = max(0.0, run["process_wall_s"] - sum(phases.values()))
    return phases


def bench_compare(quick: bool = False, horizon: int | None = None, workers: int | None = None) -> dict[str, Any]:
    """The main job's time by phase, on a first run and again, against the zero policy on the same
    scenarios (module docstring). ``quick``: the quick suite; ``horizon``: every episode capped at
    that many steps (smoke runs; the goals are then not judged); ``workers``: compare's
    ``--workers`` (default: compare's, every core)."""
    from .evaluation.parallel import available_cores

    workers = available_cores() if workers is None else int(workers)
    base = ["--quick"] if quick else []
    base += ["--workers", str(workers)] + (["--horizon", str(horizon)] if horizon is not None else [])
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        root = Path(tmp)
        numba = root / "numba"
        suite = _run_compare(base, root / "suite", root / "cache", numba)
        again = _run_compare(base, root / "again", root / "cache-again", numba)
        floor = _run_compare([*base, "--policy", "zero", "--no-agents", "--no-optimum", "--no-plots"], root / "zero",
                             root / "cache-zero", numba)
    family = {k.removeprefix("rollouts_"): v for k, v in suite.get("work_s", {}).items()}
    peak = suite["peak_rss_MB"]
    wall = suite["process_wall_s"]
    res: dict[str, Any] = {
        "suite": "quick" if quick else "default", "horizon": horizon, "workers": suite.get("workers", workers),
        "wall_s": wall, "phases_s": _phases(suite), "rollouts_by_family_s": family,
        "again": {"wall_s": again["process_wall_s"], "phases_s": _phases(again)},
        "zero_policy": {"wall_s": floor["process_wall_s"], "phases_s": _phases(floor)},
        "peak_rss_MB": peak,
    }
    ratios = {
        "wall_over_zero_policy": wall / floor["process_wall_s"],
        "rollouts_over_zero_policy": suite["phases_s"].get("rollouts", 0.0) / max(floor["phases_s"].get("rollouts", 0.0),
                                                                                    1e-9),
        "wall_s": wall,
        "again_wall_s": again["process_wall_s"],
        "peak_GB": (peak.get("total") or peak["max"]) / 1024,
    }
    judged = horizon is None
    goals = {"wall_over_zero_policy": None, "rollouts_over_zero_policy": None,
             "wall_s": (QUICK_GOAL_S if quick else FULL_GOAL_S) if judged else None, "again_wall_s": None,
             "peak_GB": FULL_PEAK_GOAL_GB if judged and not quick else None}
    res.update(ratios=ratios, goals=goals, lower_is_better=tuple(ratios))
    return res


def print_compare(res: dict[str, Any]) -> None:
    """The phases, the families and the ratios, one line each."""
    print(f"  suite {res['suite']!r}" + (f", horizon {res['horizon']}" if res["horizon"] else "")
          + f", {res['workers']} worker(s): {res['wall_s']:.1f} s on a first run (every kernel compiled), "
          f"{res['again']['wall_s']:.1f} s again, zero policy alone {res['zero_policy']['wall_s']:.1f} s")
    for name, s in res["phases_s"].items():
        print(f"  phase {name:30s} {s:8.2f} s  ({s / res['wall_s']:5.1%})")
    for name, s in res["rollouts_by_family_s"].items():
        print(f"  rollouts of the {name:21s} {s:8.2f} s")
    peak = res["peak_rss_MB"]
    together = f"{peak['total']:.0f} MB in all (the processes' peaks summed"
    together += f"; {peak['concurrent']:.0f} MB at the fullest sampled instant)" if peak.get("concurrent") else ")"
    print(f"  peak memory {together}: {peak['self']:.0f} MB (this process), {peak['children']:.0f} MB (largest worker)")
