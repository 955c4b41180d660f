"""The Ray connection of ``sweep`` and ``tune``: a local Ray started in this process (embedded:
nothing to install or start but the ``ray`` package), or a running cluster (``--address``)."""

from __future__ import annotations

import os
from typing import Any

from .errors import UsageError

__all__ = ["THREAD_VARIABLES", "start_ray"]

#: Environment variables that pin a task's math libraries (Ray sets ``OMP_NUM_THREADS`` itself).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def start_ray(address: str | None, num_cpus: int | None, threads: int = 1) -> bool:
    """Connect to Ray: ``address`` (a cluster), else a local Ray in this process with
    ``num_cpus`` CPUs; its workers' OpenMP/MKL/OpenBLAS threads pinned to ``threads`` (the job's
    ``runtime_env``). Returns whether this call started it (then the caller shuts it down)."""
    try:
        import ray
    except ImportError:
        raise UsageError("sweep and tune need Ray (pip install 'ray>=2.9')") from None
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
                              "runtime_env": {"env_vars": {v: str(threads) for v in THREAD_VARIABLES}}}
    if address:
        if num_cpus is not None:
            raise UsageError("--num-cpus sizes a local Ray; with --address the cluster's CPUs are used")
        kwargs["address"] = address
    else:
        kwargs["num_cpus"] = num_cpus or os.cpu_count() or 1
    try:
        ray.init(**kwargs)
    except ConnectionError as exc:
        raise UsageError(f"--address {address}: cannot connect to a Ray cluster ({exc})") from None
    return True
