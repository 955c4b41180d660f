"""Where the independent units of an evaluation run: in this process, in worker processes of this
machine, or as tasks on a Ray cluster; and what a run measures of itself (phase times, peak memory).

:func:`train.evaluation.protocol.evaluate` splits a run into units that share nothing but their
inputs (the rollout of the model-based policies of a group of scenarios that share an episode,
each agent on that group, each certified optimum) and gives them to an executor:

- :class:`LocalPool`: ``concurrent.futures.ProcessPoolExecutor`` with ``workers`` spawned
  processes (fresh interpreters, not forks of a process with BLAS, tqdm and torch threads), their
  math libraries pinned to one thread each (the environment they start with, and the initializer),
  each ended by the system when the process that started it dies;
- :class:`RayPool`: each unit a Ray task (one CPU) on the Ray this process is connected to
  (:func:`train.ray_cluster.start_ray`: a local Ray, or a cluster with ``--address``).

Both have ``submit(fn, *args) -> concurrent.futures.Future``; the results are merged in the order of
the units, so that a run gives the same numbers, bit for bit, with any executor. On this machine
the agents' units run in the calling process, beside the workers (its agents are loaded; a worker
would first import torch and load them, seconds each); Ray tasks load them from their folders
(never pickled with their torch model). Certified optima go
through :class:`SharedOptimumPool`: the shipped table and the disk cache are read by the caller,
what they lack is solved on the executor and written to the cache atomically
(:func:`train.io.write_json`: two workers writing the same optimum replace the file with the
same content, never a partial one).
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import multiprocessing
import os
import resource
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .optimum import OptimumPool

__all__ = ["THREAD_VARIABLES", "available_cores", "pin_threads", "start_worker", "LocalPool", "RayPool", "SharedOptimumPool",
           "AgentFolder", "Phases", "MemoryMonitor", "MEMORY", "start_memory_monitor", "peak_rss_mb"]

#: Environment variables that pin a worker's math libraries to one thread.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def available_cores() -> int:
    """The cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` where that is
    not available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def pin_threads() -> None:
    """A worker's initializer: one thread for OpenMP, OpenBLAS, MKL and numba (for libraries loaded
    from now on) and for torch (if it is loaded already; it reads ``OMP_NUM_THREADS`` otherwise)."""
    for var in THREAD_VARIABLES:
        os.environ[var] = "1"
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def start_worker(parent: int) -> None:
    """A worker process's initializer: :func:`pin_threads`, and (Linux) SIGKILL when ``parent``, the
    process that started it, dies: a command killed mid-run leaves no worker behind (still
    computing, holding the command's output pipes open)."""
    pin_threads()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != parent:  # it died before the call
        os._exit(1)


@contextlib.contextmanager
def _pinned_environment() -> Iterator[None]:
    """``os.environ`` with :data:`THREAD_VARIABLES` set to 1 inside the block (a spawned worker
    starts with it: its BLAS is loaded pinned), restored after."""
    saved = {v: os.environ.get(v) for v in THREAD_VARIABLES}
    os.environ.update({v: "1" for v in THREAD_VARIABLES})
    try:
        yield
    finally:
        for v, value in saved.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


class LocalPool:
    """``workers`` spawned worker processes of this machine (module docstring).

    Args:
        workers: processes (>= 1).

    Raises:
        ValueError: ``workers`` below 1.
    """

    def __init__(self, workers: int) -> None:
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = int(workers)
        #: the agents' units run in the calling process, beside the workers (:func:`~train.evaluation.protocol.evaluate`)
        self.agents_here = True
        self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=start_worker, initargs=(os.getpid(),))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """``fn(*args)`` in a worker (``fn`` and ``args`` picklable). A worker starts when a job
        finds none idle (up to ``workers``), here, with the pinned environment."""
        with _pinned_environment():
            return self._executor.submit(fn, *args)

    def close(self) -> None:
        """Cancel what has not started, wait for the workers to end (their peak memory is then
        counted in ``RUSAGE_CHILDREN``)."""
        self._executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RayPool:
    """Units as Ray tasks of one CPU each, on the Ray this process is connected to
    (:func:`train.ray_cluster.start_ray`); ``workers``: the cluster's CPUs."""

    def __init__(self) -> None:
        import ray

        if not ray.is_initialized():
            raise RuntimeError("RayPool needs a connected Ray (train.ray_cluster.start_ray)")
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.agents_here = False
        self._task = ray.remote(num_cpus=1, max_retries=0)(_pinned_call)
        self._refs: list[Any] = []

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """``fn(*args)`` as a Ray task (its threads pinned to one, :func:`pin_threads`)."""
        ref = self._task.remote(fn, *args)
        self._refs.append(ref)
        return ref.future()

    def close(self) -> None:
        """Cancel the tasks not finished."""
        import ray

        for ref in self._refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref)
        self._refs.clear()

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _pinned_call(fn: Callable[..., Any], *args: Any) -> Any:
    pin_threads()
    return fn(*args)


class SharedOptimumPool(OptimumPool):
    """An :class:`OptimumPool` that solves on a run's executor (:class:`LocalPool`,
    :class:`RayPool`) instead of processes of its own: the shipped table and the disk cache are
    read here; a solved optimum is written to the cache by the worker and, if that worker's
    disk is not this one (a Ray cluster without shared storage), here when it arrives
    (``OptimumPool(executor=...)``)."""

    def __init__(self, executor: Any, cache_dir: str | Path | None = None, **kwargs: Any) -> None:
        super().__init__(workers=0, cache_dir=cache_dir, executor=executor, **kwargs)


@dataclass(frozen=True)
class AgentFolder:
    """A loaded agent as a worker receives it: its folder and the module of its class, whose
    ``load_agent(path)`` loads it again there (its torch model is not pickled)."""

    path: str
    module: str

    @classmethod
    def of(cls, agent: Any) -> AgentFolder | None:
        """The folder of ``agent`` if it was loaded from one by its module's ``load_agent``, else None."""
        path = getattr(agent, "path", None)
        module = type(agent).__module__
        if path is None or not callable(getattr(importlib.import_module(module), "load_agent", None)):
            return None
        return cls(str(Path(path).resolve()), module)

    def load(self) -> Any:
        """The agent, loaded once per process."""
        key = (self.module, self.path)
        if key not in _AGENTS:
            _AGENTS[key] = importlib.import_module(self.module).load_agent(self.path)
        return _AGENTS[key]


_AGENTS: dict[tuple[str, str], Any] = {}


class Phases:
    """Wall time by phase: ``with phases("plots"): ...`` adds the block's seconds to ``plots``
    (``seconds``: the phases in the order first met; they do not overlap); ``work``: seconds of
    work by kind measured inside a phase (e.g. the rollouts by policy family, in the workers when
    there are workers: their sum may exceed the phase's wall time)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.work: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)


class MemoryMonitor:
    """The resident memory of this process and of every process it started (its workers, theirs),
    sampled every ``interval`` seconds by a daemon thread from ``/proc`` (Linux; elsewhere it
    records nothing): ``concurrent`` the largest sum of their resident sets at one sampled
    instant (the run's peak as a whole, to the sampling's resolution), and each process's own
    peak (``VmHWM``, the kernel's high-water mark, read at each sample), whose sum bounds the
    run's peak from above."""

    def __init__(self, interval: float = 0.05) -> None:
        self.interval = float(interval)
        self.concurrent_kb = 0
        self.peaks_kb: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def available(self) -> bool:
        """Whether this system has ``/proc/self/status`` to read."""
        return os.path.exists("/proc/self/status")

    def start(self) -> MemoryMonitor:
        """Start sampling (once; a started monitor goes on until :meth:`stop`)."""
        if self._thread is None and self.available:
            self.sample()
            self._thread = threading.Thread(target=self._run, name="memory-monitor", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop sampling (one last sample first)."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            self.sample()

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.sample()

    def sample(self) -> None:
        """One sample of this process and its descendants."""
        total = 0
        for pid in _process_tree(os.getpid()):
            rss, hwm = _status_kb(pid)
            total += rss
            if hwm:
                self.peaks_kb[pid] = max(self.peaks_kb.get(pid, 0), hwm)
        self.concurrent_kb = max(self.concurrent_kb, total)

    def others_peak_kb(self) -> int:
        """The sum of the peaks of the processes other than this one."""
        me = os.getpid()
        return sum(v for pid, v in self.peaks_kb.items() if pid != me)


def _process_tree(root: int) -> list[int]:
    """``root`` and its descendants (``/proc/<pid>/task/<tid>/children``)."""
    tree, i = [root], 0
    while i < len(tree):
        try:
            tasks = os.listdir(f"/proc/{tree[i]}/task")
        except OSError:
            tasks = []
        for tid in tasks:
            try:
                with open(f"/proc/{tree[i]}/task/{tid}/children") as fh:
                    tree += [int(x) for x in fh.read().split()]
            except (OSError, ValueError):
                continue
        i += 1
    return tree


def _status_kb(pid: int) -> tuple[int, int]:
    """``(VmRSS, VmHWM)`` of ``pid`` in KiB (zeros for a process that has ended)."""
    rss = hwm = 0
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return 0, 0
    return rss, hwm


#: The process's monitor: :func:`start_memory_monitor` starts it, :func:`peak_rss_mb` reads it.
MEMORY = MemoryMonitor()


def start_memory_monitor() -> MemoryMonitor:
    """Start sampling this process's memory and its workers' (:class:`MemoryMonitor`; once per process)."""
    return MEMORY.start()


def peak_rss_mb() -> dict[str, float | None]:
    """Peak resident memory in MB (``resource.getrusage``, Linux ``ru_maxrss`` in KiB, and the
    samples of :data:`MEMORY` once it has started): ``self`` (this process), ``children`` (the
    largest child process that has ended: the workers), ``max`` of the two, ``total`` (this
    process's peak plus every sampled worker's: the run's peak is at most that) and
    ``concurrent`` (the most the processes held together at one sampled instant: at least the
    run's peak to the sampling's resolution; None when nothing was sampled)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    sampled = MEMORY.concurrent_kb > 0
    others = MEMORY.others_peak_kb() / 1024
    return {"self": own, "children": children, "max": max(own, children),
            "total": own + max(others, children), "concurrent": MEMORY.concurrent_kb / 1024 if sampled else None}
