"""The optimum ``J*`` each episode is measured against: the best cost any policy could reach on the
model being simulated.

- ``thermal_model="linear"``: the exact finite-horizon LQT (:mod:`controllers.exact`) is the
  optimum, certified by its own derivation (the QP's KKT system; tests), unless its input
  saturates (``|u| = action_limit``) or the cost has the ageing term (``Q_life > 0``): then the
  certified optimum is computed as for ``"abs"``.
- ``thermal_model="abs"``: :func:`controllers.solve_optimal`, the convex relaxation of the env's
  own quadrature with a certified lower bound ``J*`` and the plan's simulated cost as upper
  bound; ``gap = (UB − LB)/LB`` is reported beside every ratio.

``J / J*`` uses the certified lower bound, so that no policy's ratio is below 1; it overstates a
policy's distance to the optimum by at most the gap. The optima of ``"abs"`` are solved in a
worker process (:class:`OptimumPool`) while the policies are simulated, and cached on disk by the
exact problem they solve (:func:`cache_key`), because the paper's Fig. 3 horizon (N = 300000)
takes about a minute per solve.

Shipped optima. The suites of ``compare`` (``default``, hence ``quick``) and ``pareto`` (the
held-out episodes × its ``Q1`` grid) are fixed and seeded: their certified optima, on both
thermal models, ship with the package (``train/evaluation/optima/*.json``, bounds, gap, the
optimal plan's metrics and the versions of the solver that certified them, keyed by
:func:`cache_key`; written by ``ema-degradation optima build``, re-solved and compared by
``ema-degradation optima check``). :class:`OptimumPool` looks an optimum up in that table first,
then in the disk cache, and solves (and caches) only what neither holds. Only entries whose
certificate holds are used: a lower bound, an upper bound at or above it, and a gap within the
tolerance they were asked with.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import multiprocessing
import os
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from ema_env.config import EnvConfig

from .metrics import episode_metrics
from .rollout import Episode

__all__ = ["Optimum", "episode_start", "certified_optimum", "plan_episode", "cache_key", "problem_definition",
           "solver_definition", "solver_versions", "is_certified", "default_cache_dir", "OptimumPool", "DEFAULT_GAP",
           "SOLVE_SETTINGS", "PLAN_METRICS", "SHIPPED_DIR", "shipped_optima", "shipped_optimum", "optimum_from_entry", "read_cached"]

#: Requested relative gap of the certified optimum.
DEFAULT_GAP = 1e-3
#: The settings of :func:`controllers.solve_optimal` every optimum here is solved with (besides
#: the gap tolerance; adaptive grouping, at most 8 solves, no extra Clarabel settings): part of
#: the key (:func:`solver_definition`).
SOLVE_SETTINGS: dict[str, Any] = {"panels": None, "max_solves": 8, "solver_settings": None}
#: The folder of the shipped optima (package data; ``ema-degradation optima build`` writes it).
SHIPPED_DIR = Path(__file__).resolve().parent / "optima"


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
    #: where this value came from: "solved" (computed in this run), "cache" (the disk cache) or
    #: "shipped" (the package's table)
    origin: str = "solved"
    #: versions of what certified it (:func:`solver_versions`), when known
    solver: dict | None = None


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
        res = solve_optimal(config, reference=reference, z0=z0, gap_tol=gap_tol, **SOLVE_SETTINGS)
        reason = ""
    except OptimalControlError as exc:
        res = exc.result
        if res is None:
            return Optimum(None, None, None, "certified QP", time.perf_counter() - t0, str(exc),
                           solver=solver_versions())
        reason = f"gap {res.gap:.3g} above {gap_tol:g}"
    plan = episode_metrics(plan_episode(config, res.z, res.u, reference), config)
    return Optimum(float(res.lower_bound), float(res.upper_bound), float(res.gap), "certified QP",
                   time.perf_counter() - t0, reason, plan, solver=solver_versions())


def plan_episode(config: EnvConfig, Z: np.ndarray, u: np.ndarray, reference: np.ndarray) -> Episode:
    """An open-loop plan (states ``Z`` (N + 1, 6), inputs ``u`` (N,)) as an :class:`Episode`
    costed under ``config`` (as the env accounts it)."""
    zero = np.zeros(u.size)
    ep = Episode(Z=np.asarray(Z, dtype=np.float64), U=np.asarray(u, dtype=np.float64),
                 r=np.asarray(reference, dtype=np.float64), tracking=zero, input=zero, degradation=zero,
                 delta_d=zero, terminal_tracking=0.0, terminal_degradation=0.0, terminated=False, reason="", seed=-1)
    return ep.recosted(config)


def _source_digest() -> str:
    """Digest of the code that computes the optimum (recorded beside each result, not keyed: a
    certified bound holds whatever code found it)."""
    import controllers._qp
    import controllers.optimal

    h = hashlib.sha256()
    for mod in (controllers.optimal, controllers._qp):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def solver_versions() -> dict[str, str]:
    """The versions of what certifies an optimum: Clarabel, NumPy, SciPy, ema-degradation, and a
    digest of the solver's code (``controllers/optimal.py``, ``controllers/_qp.py``)."""
    import clarabel
    import scipy

    from ..provenance import project_version

    return {"solver": "clarabel", "clarabel": str(clarabel.__version__), "numpy": np.__version__,
            "scipy": scipy.__version__, "ema-degradation": project_version(), "code": _source_digest()}


def problem_definition(config: EnvConfig) -> dict[str, Any]:
    """The fields of ``config`` that define the optimum's problem (the cost and the dynamics):
    task, horizon ``N``, action limit, terminal cost, thermal model and its quadrature, ``dt``, the
    model's parameters and coupling ``A2c``, the weights. Not the observation, preview, noise of
    the sensors, termination bounds or anything else a policy sees but the optimum does not."""
    m = config.model
    return {
        "task": config.task,
        "episode_steps": int(config.episode_steps),
        "action_limit": float(config.action_limit),
        "terminal_cost": bool(config.terminal_cost),
        "thermal_model": m.thermal_model,
        "abs_quadrature": [int(m.abs_panels), int(m.abs_nodes)] if m.thermal_model == "abs" else None,
        "dt": float(m.dt),
        "params": {k: float(v) for k, v in m.params.as_dict().items()},
        "A2c": np.asarray(m.A2c, dtype=np.float64).reshape(-1).tolist(),
        "weights": config.weights.as_dict(),
    }


def solver_definition(gap_tol: float) -> dict[str, Any]:
    """The solver settings that define which optimum is computed: the gap tolerance,
    :data:`SOLVE_SETTINGS` and the Clarabel settings tried in turn (``SOLVER_LADDER``)."""
    from controllers.optimal import SOLVER_LADDER

    return {"gap_tol": float(gap_tol), **SOLVE_SETTINGS, "ladder": [dict(r) for r in SOLVER_LADDER]}


def cache_key(config: EnvConfig, reference: np.ndarray, z0: np.ndarray, gap_tol: float) -> str:
    """The key of an optimum, on disk and in the shipped table: a SHA-256 digest of everything it
    depends on: :func:`problem_definition` of the configuration, the episode (the reference samples
    ``r_0 … r_N`` and the initial state, as float64), and :func:`solver_definition`."""
    h = hashlib.sha256()
    definition = {"problem": problem_definition(config), "solver": solver_definition(gap_tol)}
    h.update(json.dumps(definition, sort_keys=True).encode())
    h.update(np.ascontiguousarray(reference, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(z0, dtype=np.float64).reshape(-1).tobytes())
    return h.hexdigest()


def is_certified(lower: Any, upper: Any, gap: Any, gap_tol: float) -> bool:
    """Whether bounds read from a file are a certified optimum: finite, ``lower ≤ upper`` (either may be
    negative: with the ageing term on the linear model a current that cools the winding below
    ambient has negative ageing; ``J*`` of the paper's cost is ``≥ 0`` by its construction)
    and ``gap ≥ 0`` up to round-off (``1e-9`` relative: on the linear model both bounds are the
    same number to solver accuracy, either may be the larger), ``gap`` within ``gap_tol`` and
    consistent with the bounds."""
    try:
        lb, ub, g = float(lower), float(upper), float(gap)
    except (TypeError, ValueError):
        return False
    if not all(math.isfinite(v) for v in (lb, ub, g)) or g < -1e-9 or g > gap_tol:
        return False
    if lb > ub + 1e-9 * max(1.0, abs(ub)):
        return False
    return ub - lb <= g * max(abs(lb), 1e-12) * (1 + 1e-9) + 1e-12 * max(1.0, abs(ub))


#: The metrics of the optimal plan a shipped entry keeps: those ``pareto`` draws the optimum's
#: front with (:func:`train.pareto.pareto_points`; ``compare`` and ``evaluate`` use only the bounds).
PLAN_METRICS = ("J", "J_degradation", "rmse", "peak_temperature", "sum_dd2", "life_consumed")


def optimum_from_entry(entry: dict[str, Any], origin: str) -> Optimum:
    """The :class:`Optimum` of a table entry (:func:`shipped_optima`): its ``plan`` holds the
    metrics :data:`PLAN_METRICS` only."""
    plan = entry.get("plan")
    if plan is not None:
        plan = {m: plan[m] for m in PLAN_METRICS if m in plan}
    return Optimum(float(entry["lower_bound"]), float(entry["upper_bound"]), float(entry["gap"]),
                   str(entry.get("source", "certified QP")), float(entry.get("seconds", 0.0)), "", plan,
                   origin=origin, solver=entry.get("solver"))


def _read_table(path: Path) -> dict[str, dict[str, Any]]:
    """The certified entries of one shipped file, each with its solver's versions (the file lists
    them once, ``solvers``; an entry names its own by index); an unreadable file or entry is skipped."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        tol = float(data["gap_tol"])
        entries = data["entries"]
        solvers = list(data.get("solvers", []))
    except (OSError, ValueError, TypeError, KeyError):
        return {}
    out = {}
    for key, e in entries.items():
        if not isinstance(e, dict) or not is_certified(e.get("lower_bound"), e.get("upper_bound"), e.get("gap"), tol):
            continue
        solver = e.get("solver")
        if isinstance(solver, int) and not isinstance(solver, bool):
            solver = solvers[solver] if 0 <= solver < len(solvers) else None
        out[key] = {**e, "solver": solver}
    return out


@functools.lru_cache(maxsize=4)
def shipped_optima(folder: str | None = None) -> dict[str, dict[str, Any]]:
    """Every certified entry of the shipped tables (``folder``: default :data:`SHIPPED_DIR`), by
    key; read once per process."""
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(Path(folder or SHIPPED_DIR).glob("*.json")):
        out.update(_read_table(path))
    return out


def shipped_optimum(key: str) -> Optimum | None:
    """The shipped optimum of this key (:func:`cache_key`), or None."""
    entry = shipped_optima().get(key)
    return None if entry is None else optimum_from_entry(entry, "shipped")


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


def read_cached(path: str | Path, gap_tol: float) -> Optimum | None:
    """The optimum cached in ``path`` if it is there and certified to ``gap_tol``
    (:func:`is_certified`; else None: it will be solved again)."""
    try:
        opt = Optimum(**json.loads(Path(path).read_text()))
    except (OSError, ValueError, TypeError):
        return None
    if opt.reason or not is_certified(opt.J_star, opt.upper_bound, opt.gap, gap_tol):
        return None
    return replace(opt, origin="cache")


class OptimumPool:
    """Certified optima: looked up in the shipped table, then in the disk cache, else solved in a
    worker process while the caller simulates (and cached).

    Args:
        workers: processes (0: solve in the calling process when :meth:`result` is asked).
        cache_dir: folder of cached optima (None: no disk cache, neither read nor written).
        gap_tol: requested gap.
        shipped: look up the package's table of optima first (:func:`shipped_optima`); False
            solves everything the disk cache does not hold.
        executor: solve on this executor (``submit(fn, *args) -> Future``: a run's
            :class:`~train.evaluation.parallel.LocalPool` or :class:`~train.evaluation.parallel.RayPool`)
            instead of processes of the pool's own (``workers`` is then not used); a solved optimum
            the worker could not write to this disk's cache (a Ray cluster without shared storage) is
            written here when it arrives.
    """

    def __init__(self, workers: int = 1, cache_dir: str | Path | None = None, gap_tol: float = DEFAULT_GAP,
                 shipped: bool = True, executor: Any = None) -> None:
        self.gap_tol = float(gap_tol)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.shipped = bool(shipped)
        self.executor = executor
        self._workers = int(workers)
        self._pool: ProcessPoolExecutor | None = None
        self._jobs: dict[str, Future | Optimum | tuple] = {}

    def lookup(self, key: str) -> Optimum | None:
        """The optimum of ``key`` from the shipped table or the disk cache, without solving."""
        if self.shipped:
            opt = shipped_optimum(key)
            if opt is not None:
                return opt
        path = self._cache_path(key)
        return None if path is None else read_cached(path, self.gap_tol)

    def _cache_path(self, key: str) -> Path | None:
        return None if self.cache_dir is None else self.cache_dir / "optimum" / f"{key}.json"

    def submit(self, config: EnvConfig, reference: np.ndarray, z0: np.ndarray) -> str:
        """Start (or find in the shipped table or the cache) the optimum of an episode; returns its key."""
        key = cache_key(config, reference, z0, self.gap_tol)
        if key in self._jobs:
            return key
        found = self.lookup(key)
        if found is not None:
            self._jobs[key] = found
            return key
        path = self._cache_path(key)
        self._jobs[key] = self._launch(config, reference, z0, None if path is None else str(path))
        return key

    def _launch(self, config: EnvConfig, reference: np.ndarray, z0: np.ndarray, path: str | None) -> Future | tuple:
        """Start solving an optimum neither the table nor the cache holds."""
        if self.executor is not None:
            return self.executor.submit(_solve_and_store, config, reference, z0, self.gap_tol, path)
        if self._workers <= 0:
            return (config, reference, z0, path)
        if self._pool is None:
            from .parallel import start_worker  # (parallel imports this module)

            # spawn: a fresh interpreter, not a fork of a process with BLAS, tqdm and torch threads;
            # the worker ends with this process, even when it is killed
            self._pool = ProcessPoolExecutor(max_workers=self._workers,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=start_worker, initargs=(os.getpid(),))
        return self._pool.submit(_solve_and_store, config, reference, z0, self.gap_tol, path)

    def result(self, key: str) -> Optimum:
        """The optimum of a submitted episode (waits for it)."""
        job = self._jobs[key]
        if isinstance(job, Future):
            job = job.result()
            if self.executor is not None:
                self._store_here(key, job)
        elif isinstance(job, tuple):
            job = _solve_and_store(*job[:3], self.gap_tol, job[3])
        self._jobs[key] = job
        return job

    def _store_here(self, key: str, opt: Optimum) -> None:
        """Write an optimum solved on :attr:`executor` to the cache if its worker's disk is not this one."""
        path = self._cache_path(key)
        if path is not None and not path.is_file() and opt.J_star is not None and not opt.reason:
            from ..io import write_json

            with contextlib.suppress(OSError):  # a read-only cache: the value is still returned
                write_json(path, asdict(opt))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> OptimumPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ----------------------------------------------------------------------------- the shipped table
#: The suites whose optima ship: ``compare``'s ``default`` (``quick`` is a part of it),
#: ``pareto``'s held-out episodes at every ``Q1`` of its default grid (``--quick`` is a part of it)
#: and ``pareto --objective ageing``'s groups at every ``Q_life`` of their default grids
#: (``pareto_ageing``; ``--quick`` and ``--groups`` are parts of it).
SHIPPED_SUITES = ("compare", "pareto", "pareto_ageing")
SHIPPED_THERMAL_MODELS = ("linear", "abs")
#: Version of the shipped files' layout.
TABLE_FORMAT = 1


@dataclass(frozen=True)
class Problem:
    """One optimum of a shipped suite: the scenario's name, its configuration, episode and key."""

    scenario: str
    config: EnvConfig
    reference: np.ndarray
    z0: np.ndarray
    key: str


def table_path(suite: str, thermal_model: str, folder: str | Path | None = None) -> Path:
    """The file of one suite and thermal model: ``<folder>/<suite>_<thermal_model>.json``."""
    return Path(folder or SHIPPED_DIR) / f"{suite}_{thermal_model}.json"


def shipped_scenarios(suite: str) -> list[Any]:
    """The scenarios of a shipped suite (:data:`SHIPPED_SUITES`).

    Raises:
        ValueError: an unknown suite (naming the accepted ones).
    """
    from .scenarios import heldout_scenarios
    from .scenarios import suite as named_suite

    if suite == "compare":
        return named_suite("default")
    if suite == "pareto":
        from ..pareto import DEFAULT_Q1_GRID, pareto_scenarios

        return pareto_scenarios(heldout_scenarios(), DEFAULT_Q1_GRID)
    if suite == "pareto_ageing":
        from ..pareto_ageing import DEFAULT_Q_LIFE_GRIDS, ageing_groups, q_life_scenarios

        return [sc for g, episodes in ageing_groups().items()
                for sc in q_life_scenarios(episodes, DEFAULT_Q_LIFE_GRIDS[g], g)]
    raise ValueError(f"suite must be one of {list(SHIPPED_SUITES)}, got {suite!r}")


def shipped_problems(suite: str, thermal_model: str, gap_tol: float = DEFAULT_GAP) -> list[Problem]:
    """The optima of a shipped suite on a thermal model, shortest episodes first.

    Raises:
        ValueError: an unknown suite or thermal model.
    """
    from .protocol import scenario_configs

    if thermal_model not in SHIPPED_THERMAL_MODELS:
        raise ValueError(f"thermal_model must be one of {list(SHIPPED_THERMAL_MODELS)}, got {thermal_model!r}")
    scen = shipped_scenarios(suite)
    out = []
    for sc, cfg in zip(scen, scenario_configs(scen, {"thermal_model": thermal_model})):
        ref, z0 = episode_start(cfg, sc.seed)
        out.append(Problem(sc.name, cfg, ref, z0, cache_key(cfg, ref, z0, gap_tol)))
    return sorted(out, key=lambda p: p.config.episode_steps)


def _entry(problem: Problem, opt: Optimum) -> dict[str, Any]:
    return {"scenario": problem.scenario, "steps": int(problem.config.episode_steps),
            "Q1": float(problem.config.weights.Q1[0, 0]), "lower_bound": opt.J_star,
            "upper_bound": opt.upper_bound, "gap": opt.gap, "source": opt.source, "seconds": round(opt.seconds, 3),
            "solver": opt.solver or solver_versions(), "plan": opt.plan}


def _write_table(path: Path, suite: str, thermal_model: str, gap_tol: float, entries: dict[str, dict]) -> None:
    """The table as JSON, one entry per line (small diffs), atomically: the solvers' versions
    listed once (``solvers``, an entry names its own by index), the plan's :data:`PLAN_METRICS`."""
    from ..io import atomic_write_text, to_jsonable

    solvers: list[dict] = []
    rows = []
    for key, e in sorted(entries.items(), key=lambda kv: (kv[1]["steps"], kv[1]["scenario"])):
        solver = to_jsonable(e.get("solver") or {})
        if solver not in solvers:
            solvers.append(solver)
        plan = e.get("plan")
        plan = None if plan is None else {m: plan[m] for m in PLAN_METRICS if plan.get(m) is not None}
        rows.append((key, {**e, "solver": solvers.index(solver), "plan": plan}))
    head = {"format": TABLE_FORMAT, "suite": suite, "thermal_model": thermal_model, "gap_tol": gap_tol,
            "key": "train.evaluation.optimum.cache_key", "written_by": "ema-degradation optima build",
            "solvers": solvers}
    lines = [json.dumps(to_jsonable(head))[:-1] + ', "entries": {']
    for i, (key, e) in enumerate(rows):
        lines.append(f" {json.dumps(key)}: {json.dumps(to_jsonable(e))}" + ("," if i + 1 < len(rows) else ""))
    lines.append("}}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def _previous_cache_key(config: EnvConfig, reference: np.ndarray, z0: np.ndarray, gap_tol: float) -> str:
    """The disk cache's key of version 0.2.0 (the whole configuration and the solver's code
    digest): the build reads optima cached under it."""
    h = hashlib.sha256()
    h.update(json.dumps(config.as_dict(), sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(reference, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(z0, dtype=np.float64).tobytes())
    h.update(repr(float(gap_tol)).encode())
    h.update(_source_digest().encode())
    return h.hexdigest()


def build_table(suite: str, thermal_model: str, *, folder: str | Path | None = None,
                cache_dir: str | Path | None = None, gap_tol: float = DEFAULT_GAP,
                log: Any = print) -> dict[str, Any]:
    """Write the shipped table of one suite and thermal model (:func:`table_path`): each optimum
    taken from the tables already in ``folder``, else from the disk cache ``cache_dir`` (its
    current or previous key; None: no cache), else solved here (and cached); only certified ones
    are kept. The file is rewritten atomically after each new entry (an interrupted build keeps
    what it has). Returns ``{"path", "entries", "reused", "cached", "solved", "missing"}``
    (``missing``: the scenarios not certified, with the reason).

    Raises:
        ValueError: an unknown suite or thermal model.
    """
    folder = Path(folder or SHIPPED_DIR)
    path = table_path(suite, thermal_model, folder)
    problems = shipped_problems(suite, thermal_model, gap_tol)
    known: dict[str, dict] = {}
    for p in sorted(folder.glob("*.json")):
        known.update(_read_table(p))
    cache = None if cache_dir is None else Path(cache_dir) / "optimum"
    entries: dict[str, dict] = {}
    counts = {"reused": 0, "cached": 0, "solved": 0}
    missing: list[dict[str, str]] = []
    for i, prob in enumerate(problems):
        where = f"[{i + 1}/{len(problems)}] {suite} {thermal_model} {prob.scenario} (N = {prob.config.episode_steps})"
        if prob.key in known:
            entries[prob.key] = {**known[prob.key], "scenario": prob.scenario}
            counts["reused"] += 1
            continue
        opt = None
        if cache is not None:
            for key in (prob.key, _previous_cache_key(prob.config, prob.reference, prob.z0, gap_tol)):
                opt = read_cached(cache / f"{key}.json", gap_tol)
                if opt is not None:
                    counts["cached"] += 1
                    log(f"{where}: from the cache")
                    break
        if opt is None:
            opt = _solve_and_store(prob.config, prob.reference, prob.z0, gap_tol,
                                   None if cache is None else str(cache / f"{prob.key}.json"))
            ok = not opt.reason and is_certified(opt.J_star, opt.upper_bound, opt.gap, gap_tol)
            log(f"{where}: solved in {opt.seconds:.1f} s, gap {opt.gap if opt.gap is not None else float('nan'):.2g}"
                + ("" if ok else f", NOT certified: {opt.reason}"))
            if not ok:
                missing.append({"scenario": prob.scenario, "reason": opt.reason or "not certified"})
                continue
            counts["solved"] += 1
        entries[prob.key] = _entry(prob, opt)
        _write_table(path, suite, thermal_model, gap_tol, entries)
    _write_table(path, suite, thermal_model, gap_tol, entries)
    shipped_optima.cache_clear()
    return {"path": path, "entries": len(entries), **counts, "missing": missing}
