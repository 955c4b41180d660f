"""The Ray connection of ``sweep`` and ``tune``: a local Ray started in this process (embedded:
nothing to install or start but the ``ray`` package), or a running cluster (``--address``)."""

from __future__ import annotations

import os
import socket
from typing import Any

from .errors import UsageError

__all__ = ["THREAD_VARIABLES", "CONNECT_TIMEOUT", "parse_address", "check_ray_request", "start_ray"]

#: Environment variables that pin a task's math libraries (Ray sets ``OMP_NUM_THREADS`` itself).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


#: Seconds to wait for a TCP connection to ``--address`` before refusing it.
CONNECT_TIMEOUT = 2.0


def parse_address(address: str) -> tuple[str, int]:
    """``(host, port)`` of ``--address`` given as ``host:port`` or ``ray://host:port`` (an IPv6
    host in brackets, ``[::1]:6379``).

    Raises:
        UsageError: naming ``--address`` and the accepted forms.
    """
    accepted = "accepted: host:port, ray://host:port (port 1..65535) or auto"
    text = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port_text = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or any(c.isspace() or c in "/@" for c in host) or not port_text.isdigit():
        raise UsageError(f"--address {address}: not a Ray address; {accepted}")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise UsageError(f"--address {address}: port {port} is out of range; {accepted}")
    return host, port


def _answers(host: str, port: int, timeout: float) -> str | None:
    """None if something accepts a TCP connection at ``host:port`` within ``timeout`` s, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except socket.gaierror as exc:
        return f"unknown host: {exc.strerror or exc}"
    except TimeoutError:
        return f"no answer within {timeout:g} s"
    except ConnectionRefusedError:
        return "connection refused"
    except OSError as exc:
        return exc.strerror or str(exc)


def _auto_address() -> str | None:
    """The address ``--address auto`` stands for, as Ray finds it (``RAY_ADDRESS``, else the
    cluster started last on this machine); None when Ray's lookup is not available here.

    Raises:
        UsageError: Ray finds no running cluster.
    """
    try:
        from ray._private import services  # Ray's own lookup (not a public API: used only if present)

        found = services.canonicalize_bootstrap_address("auto")
    except ConnectionError as exc:
        raise UsageError(f"--address auto: no running Ray cluster found ({exc})") from None
    except Exception:  # noqa: BLE001 - another Ray version: leave the lookup to ray.init
        return None
    return found if isinstance(found, str) else None


def check_ray_request(address: str | None, num_cpus: int | None, cpus_per_run: float | None = None,
                      timeout: float = CONNECT_TIMEOUT) -> None:
    """Check the Ray flags before any folder is made or Ray started: ``--address`` parses
    (:func:`parse_address`; ``auto``: the address Ray would use) and something listens there (a TCP connection
    within ``timeout`` s), ``--num-cpus`` is not combined with it, and ``--cpus-per-run`` fits the
    local Ray (``--num-cpus``, default this machine's CPUs); a cluster's CPUs are checked when
    Ray has connected (:func:`start_ray`).

    Raises:
        UsageError: naming the flag(s).
    """
    if address:
        if num_cpus is not None:
            raise UsageError("--num-cpus sizes a local Ray; with --address the cluster's CPUs are used")
        target = _auto_address() if address == "auto" else address
        if target is not None:
            host, port = parse_address(target)
            why = _answers(host, port, timeout)
            if why is not None:
                shown = address if target == address else f"{address} ({target})"
                raise UsageError(f"--address {shown}: no Ray head answers there ({why})")
        return
    available = num_cpus or os.cpu_count() or 1
    if cpus_per_run is not None and cpus_per_run > available:
        flag = f"--num-cpus {num_cpus}" if num_cpus else f"this machine's {available} CPUs (--num-cpus)"
        raise UsageError(f"--cpus-per-run {cpus_per_run:g} is more than {flag}: no run could ever start; "
                         f"give --cpus-per-run <= {available}")


def start_ray(address: str | None, num_cpus: int | None, threads: int = 1, cpus_per_run: float | None = None) -> bool:
    """Connect to Ray: ``address`` (a cluster), else a local Ray in this process with
    ``num_cpus`` CPUs; its workers' OpenMP/MKL/OpenBLAS threads pinned to ``threads`` (the job's
    ``runtime_env``). Returns whether this call started it (then the caller shuts it down).

    Raises:
        UsageError: Ray is not installed, the flags are refused (:func:`check_ray_request`), the
            cluster cannot be reached, or its CPUs are fewer than ``cpus_per_run``.
    """
    try:
        import ray
    except ImportError:
        raise UsageError("sweep and tune need Ray (pip install 'ray>=2.9')") from None
    if ray.is_initialized():
        return False
    check_ray_request(address, num_cpus, cpus_per_run)
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
                              "runtime_env": {"env_vars": {v: str(threads) for v in THREAD_VARIABLES}}}
    if address:
        kwargs["address"] = address
    else:
        kwargs["num_cpus"] = num_cpus or os.cpu_count() or 1
    try:
        ray.init(**kwargs)
    except ConnectionError as exc:
        raise UsageError(f"--address {address}: cannot connect to a Ray cluster ({exc})") from None
    if address and cpus_per_run is not None:
        cluster = float(ray.cluster_resources().get("CPU", 0.0))
        if cpus_per_run > cluster:
            ray.shutdown()
            raise UsageError(f"--cpus-per-run {cpus_per_run:g} is more than the {cluster:g} CPUs of the Ray "
                             f"cluster at --address {address}: no run could ever start")
    return True
