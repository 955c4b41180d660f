"""The optimum ``J*`` each episode is measured against: the best cost any policy could reach on the
model being simulated.

- ``thermal_model="linear"``: the exact finite-horizon LQT (:mod:`controllers.exact`) is the
  optimum, certified by its own derivation (the QP's KKT system; tests), unless its input
  saturates (``|u| = action_limit``): then the bounded optimum is computed as for ``"abs"``.
- ``thermal_model="abs"``: :func:`controllers.solve_optimal`, the convex relaxation of the env's
  own quadrature with a certified lower bound ``J*`` and the plan's simulated cost as upper
  bound; ``gap = (UB − LB)/LB`` is reported beside every ratio.

``J / J*`` uses the certified lower bound, so that no policy's ratio is below 1; it overstates a
policy's distance to the optimum by at most the gap. The optima of ``"abs"`` are solved in a
worker process (:class:`OptimumPool`) while the policies are simulated, and cached on disk by the
exact problem they solve (:func:`cache_key`), because the paper's Fig. 3 horizon (N = 300000)
takes about a minute per solve.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from ema_env.config import EnvConfig

from .metrics import episode_metrics
from .rollout import Episode

__all__ = ["Optimum", "episode_start", "certified_optimum", "plan_episode", "cache_key", "default_cache_dir", "OptimumPool",
           "DEFAULT_GAP"]

#: Requested relative gap of the certified optimum.
DEFAULT_GAP = 1e-3


@dataclass(frozen=True)
class Optimum:
    """``J*`` of one episode: ``J_star`` (the certified lower bound; for the exact LQT its cost),
    ``upper_bound`` (the cost of a feasible plan), ``gap``, ``source`` ("exact LQT" or
    "certified QP"), ``seconds`` to compute it, ``plan`` (the metrics of the optimal plan's
    episode, :func:`train.evaluation.metrics.episode_metrics`) and ``reason`` when it could not
    be computed (then ``J_star`` is None) or its gap is above the tolerance (then ``J_star`` is
    the lower bound reached, still a valid bound: ``J / J_star`` over-states a policy's distance
    from the optimum by at most ``gap``)."""

    J_star: float | None
    upper_bound: float | None
    gap: float | None
    source: str
    seconds: float
    reason: str = ""
    plan: dict | None = None


def episode_start(config: EnvConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference ``r_0 … r_N`` and the initial state ``z_0`` of the episode
    ``gym.make(..., **kwargs).reset(seed=seed)`` (the same draws, in the same order, as the env)."""
    rng, _ = seeding.np_random(int(seed))
    ref = config.draw_reference(rng)[: config.episode_steps + 1]
    z0 = config.draw_initial_state(rng, None)
    return ref, z0


def certified_optimum(config: EnvConfig, reference: np.ndarray, z0: np.ndarray, gap_tol: float = DEFAULT_GAP,
                      ) -> Optimum:
    """:func:`controllers.solve_optimal` of the episode, as an :class:`Optimum` (a failure is
    reported in ``reason``, not raised)."""
    from controllers import OptimalControlError, solve_optimal

    t0 = time.perf_counter()
    try:
        res = solve_optimal(config, reference=reference, z0=z0, gap_tol=gap_tol)
        reason = ""
    except OptimalControlError as exc:
        res = exc.result
        if res is None:
            return Optimum(None, None, None, "certified QP", time.perf_counter() - t0, str(exc))
        reason = f"gap {res.gap:.3g} above {gap_tol:g}"
    plan = episode_metrics(plan_episode(config, res.z, res.u, reference), config)
    return Optimum(float(res.lower_bound), float(res.upper_bound), float(res.gap), "certified QP",
                   time.perf_counter() - t0, reason, plan)


def plan_episode(config: EnvConfig, Z: np.ndarray, u: np.ndarray, reference: np.ndarray) -> Episode:
    """An open-loop plan (states ``Z`` (N + 1, 6), inputs ``u`` (N,)) as an :class:`Episode`
    costed under ``config`` (as the env accounts it)."""
    zero = np.zeros(u.size)
    ep = Episode(Z=np.asarray(Z, dtype=np.float64), U=np.asarray(u, dtype=np.float64),
                 r=np.asarray(reference, dtype=np.float64), tracking=zero, input=zero, degradation=zero,
                 delta_d=zero, terminal_tracking=0.0, terminal_degradation=0.0, terminated=False, reason="", seed=-1)
    return ep.recosted(config)


def _source_digest() -> str:
    """Digest of the code that computes the optimum: a cached value is used only if it came from
    the same code."""
    import controllers._qp
    import controllers.optimal

    h = hashlib.sha256()
    for mod in (controllers.optimal, controllers._qp):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:16]


def cache_key(config: EnvConfig, reference: np.ndarray, z0: np.ndarray, gap_tol: float) -> str:
    """A digest of everything the optimum depends on: the configuration (model, parameters,
    weights, horizon, bounds), the episode (reference, initial state), the tolerance and the code."""
    h = hashlib.sha256()
    h.update(json.dumps(config.as_dict(), sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(reference, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(z0, dtype=np.float64).tobytes())
    h.update(repr(float(gap_tol)).encode())
    h.update(_source_digest().encode())
    return h.hexdigest()


def default_cache_dir() -> Path:
    """``$EMA_DEGRADATION_CACHE`` or ``~/.cache/ema-degradation`` (``$XDG_CACHE_HOME`` honoured)."""
    if os.environ.get("EMA_DEGRADATION_CACHE"):
        return Path(os.environ["EMA_DEGRADATION_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "ema-degradation"


def _solve_and_store(config: EnvConfig, reference: np.ndarray, z0: np.ndarray, gap_tol: float,
                     path: str | None) -> Optimum:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    opt = certified_optimum(config, reference, z0, gap_tol)
    if path is not None and opt.J_star is not None and not opt.reason:
        from ..io import write_json

        try:
            write_json(path, asdict(opt))
        except OSError:  # a read-only cache: the value is still returned
            pass
    return opt


class OptimumPool:
    """Certified optima solved in a worker process while the caller simulates, with a disk cache.

    Args:
        workers: processes (0: solve in the calling process when :meth:`result` is asked).
        cache_dir: folder of cached optima (None: no cache).
        gap_tol: requested gap.
    """

    def __init__(self, workers: int = 1, cache_dir: str | Path | None = None, gap_tol: float = DEFAULT_GAP) -> None:
        self.gap_tol = float(gap_tol)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        # spawn: a fresh interpreter, not a fork of a process with BLAS, tqdm and torch threads
        self._pool = (ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
                      if workers > 0 else None)
        self._jobs: dict[str, Future | Optimum | tuple] = {}

    def submit(self, config: EnvConfig, reference: np.ndarray, z0: np.ndarray) -> str:
        """Start (or find in the cache) the optimum of an episode; returns its key."""
        key = cache_key(config, reference, z0, self.gap_tol)
        if key in self._jobs:
            return key
        path = None
        if self.cache_dir is not None:
            p = self.cache_dir / "optimum" / f"{key}.json"
            if p.is_file():
                try:
                    self._jobs[key] = Optimum(**json.loads(p.read_text()))
                    return key
                except (OSError, ValueError, TypeError):
                    pass
            path = str(p)
        if self._pool is not None:
            self._jobs[key] = self._pool.submit(_solve_and_store, config, reference, z0, self.gap_tol, path)
        else:
            self._jobs[key] = (config, reference, z0, path)
        return key

    def result(self, key: str) -> Optimum:
        """The optimum of a submitted episode (waits for it)."""
        job = self._jobs[key]
        if isinstance(job, Future):
            job = job.result()
        elif isinstance(job, tuple):
            job = _solve_and_store(*job[:3], self.gap_tol, job[3])
        self._jobs[key] = job
        return job

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> OptimumPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
