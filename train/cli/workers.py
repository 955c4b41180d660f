"""``--workers`` (and ``pareto``'s ``--address``) of the evaluation commands: where the run's
independent units go (:mod:`train.evaluation.parallel`), and what the run reports of itself
(peak memory, phase times in ``timing.json``)."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

from ..evaluation.optimum import OptimumPool, default_cache_dir
from ..evaluation.parallel import (
    LocalPool,
    Phases,
    RayPool,
    SharedOptimumPool,
    available_cores,
    peak_rss_mb,
    start_memory_monitor,
)
from .options import positive_int

__all__ = ["add_workers_flag", "resolve_workers", "run_pools", "timing_record", "print_peak_memory"]


def add_workers_flag(p: argparse.ArgumentParser) -> None:
    """``--workers N`` (a positive integer; default: every core this process may use)."""
    p.add_argument("--workers", type=positive_int, metavar="N",
                   help=f"worker processes for the independent parts of the run (default: the cores this process "
                        f"may use, {available_cores()} here; 1: everything in this process); the results are the "
                        "same, bit for bit, with any number")


def resolve_workers(workers: int | None) -> int:
    """``--workers``, or every available core."""
    return available_cores() if workers is None else int(workers)


@contextlib.contextmanager
def run_pools(workers: int, no_cache: bool, ray: bool = False) -> Iterator[tuple[Any, OptimumPool]]:
    """``(executor, optimum pool)`` of a run: with one worker and no Ray, no executor (the units
    run in this process) and the optimum pool of one worker process (the run as it always was);
    else the units and the optima on one :class:`LocalPool` of ``workers`` processes, or as Ray
    tasks (``ray``: Ray connected already). Both are closed at the end. The run's memory is
    sampled from here on, this process's and its workers' (:func:`peak_rss_mb`)."""
    start_memory_monitor()
    cache = None if no_cache else default_cache_dir()
    if not ray and workers == 1:
        with OptimumPool(workers=1, cache_dir=cache) as pool:
            yield None, pool
        return
    executor = RayPool() if ray else LocalPool(workers)
    try:
        with SharedOptimumPool(executor, cache_dir=cache) as pool:
            yield executor, pool
    finally:
        executor.close()


def timing_record(wall: float, workers: int, phases: Phases, address: str | None = None) -> dict[str, Any]:
    """The content of ``timing.json``: the wall time, the workers, the phases (wall seconds) and
    the rollouts' seconds by policy family, and the peak memory (MB)."""
    rec: dict[str, Any] = {"wall_time_s": wall, "workers": workers}
    if address is not None:
        rec["address"] = address
    rec.update(phases_s=dict(phases.seconds), work_s=dict(phases.work), peak_rss_MB=peak_rss_mb())
    return rec


def print_peak_memory(prog: str) -> dict[str, float | None]:
    """Print the run's peak memory (this process and its workers together, and each); returns it."""
    peak = peak_rss_mb()
    together = f"{peak['total']:.0f} MB at most in all (the sum of the processes' peaks"
    together += f"; {peak['concurrent']:.0f} MB at the fullest sampled instant)" if peak["concurrent"] else ")"
    print(f"{prog}: peak memory {together}: {peak['self']:.0f} MB in this process, {peak['children']:.0f} MB in the "
          "largest worker process")
    return peak
