"""The rollout engine: many episodes of one configuration stepped together, every policy on the
same episodes. It is the only place where the project runs policies for evaluation — ``evaluate``,
``compare``, ``reproduce``, the RL report and the validation episodes during training all call
:func:`simulate`.

Each row of the batch is one episode of :class:`ema_env.batched.BatchedEMA` (the simulator
of the vector env): row ``i`` is reset with ``seeds[i]`` and draws exactly what
``gym.make("EMADegradation-v0", **kwargs).reset(seed=seeds[i])`` draws. Controllers own
consecutive rows (:class:`RowController`); at every step each gives the normalised actions of its
rows from the observations, the engine clips them to ``[-1, 1]`` as the env does and steps all rows
at once. The cost terms are recorded from the simulator's own step output (``info`` of the env),
not recomputed; an episode that terminates early keeps its state and adds no cost after its end.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from ema_env.batched import AffineRollout, BatchedEMA, run_affine, run_network_policy
from ema_env.config import EnvConfig
from ema_env.cost import stage_utility, terminal_cost

__all__ = ["COMPILED_ENV", "CHUNK_BYTES", "RowController", "Episode", "Trace", "runs_compiled", "simulate"]


class RowController(Protocol):
    """What the engine needs of a policy that acts on ``rows`` consecutive rows."""

    rows: int
    #: Whether :meth:`act` reads ``obs`` (the env's observation dtype); if no controller does, the
    #: engine skips that cast.
    needs_env_observation: bool
    #: Whether the controller is a full-information reference: it is given the state
    #: ``[z, r_k … r_{k+H}]`` as ``obs64`` even when the env shows ``y`` (``observation="output"``).
    full_information: bool
    #: Optional: whether the controller acts by an affine law on the state and preview; then
    #: ``affine_law()`` gives it after :meth:`start` as ``(K (rows, N, 6), f (rows, N), Kw (rows, W))``
    #: (:class:`controllers.law.FeedbackLaw`) and the engine runs its rows in the compiled loop.
    #: compilable: bool
    #: Optional: whether the controller is a feed-forward network of its observation (a trained
    #: agent's actor); then ``network_policy(obs)`` gives the keyword arguments of
    #: :func:`ema_env.batched.run_network_policy` for rows whose first observations are ``obs``.
    #: compilable_network: bool

    def start(self, references: Sequence[np.ndarray]) -> None:
        """Episodes begin; ``references[i]`` is ``r_0 … r_N`` of row ``i``."""

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Normalised actions (rows,) at step ``k`` from the observations ``[z, r_k … r_{k+H}]`` in
        float64 (``obs64``) and as the env returns them (``obs``, the configuration's dtype)."""


@dataclass
class Episode:
    """One simulated episode of ``T ≤ N`` steps (``T < N``: it terminated early).

    Attributes:
        Z: states ``z_0 … z_T`` (T + 1, 6). U: inputs ``u_0 … u_{T−1}`` in rad (T,).
        r: references ``r_0 … r_N`` (N + 1,).
        tracking, input, degradation, delta_d, ageing: the terms of ``U_k``, ``Δd_k`` and the
            insulation's ageing ``Δa_k`` (s at ambient) per step (T,), as the environment's ``info``
            reports them.
        terminal_tracking, terminal_degradation: the terms of ``Φ_N`` (0 without a terminal cost,
            or if the episode terminated early).
        terminated, reason: whether and why it ended early.
        seed: the seed it was reset with.
        estimates: ``ẑ_{k|k}`` (T, 6) of a policy that estimates the state (``observation="output"``),
            else None.
        Q_life: the weight of the ageing in ``U_k`` (0: not in the cost).
    """

    Z: np.ndarray
    U: np.ndarray
    r: np.ndarray
    tracking: np.ndarray
    input: np.ndarray
    degradation: np.ndarray
    delta_d: np.ndarray
    terminal_tracking: float
    terminal_degradation: float
    terminated: bool
    reason: str
    seed: int
    ageing: np.ndarray | None = None
    estimates: np.ndarray | None = None
    Q_life: float = 0.0

    @property
    def steps(self) -> int:
        return int(self.U.shape[0])

    @property
    def J(self) -> float:
        """``J = Σ U_k + Φ_N`` (docs/model.md §2): the negated return."""
        J = float(self.tracking.sum() + self.input.sum() + self.degradation.sum()
                  + self.terminal_tracking + self.terminal_degradation)
        if self.Q_life > 0.0:
            J += self.Q_life * float(self.ageing.sum())
        return J

    def recosted(self, config: EnvConfig) -> Episode:
        """The same trajectory costed under ``config``'s weights and terminal setting (the same
        dynamics): for a policy that does not read the weights, an episode under other weights
        need not be simulated again."""
        T = self.steps
        _, e, ui, de, dd, age = stage_utility(config.weights, config.model, self.Z[:-1], self.U, self.r[:T], self.Z[1:])
        phi_e = phi_d = 0.0
        if config.terminal_cost and not self.terminated:
            _, pe, pd, _ = terminal_cost(config.weights, config.model, self.Z[-1], self.r[T])
            phi_e, phi_d = float(pe), float(pd)
        return replace(self, tracking=e, input=ui, degradation=de, delta_d=dd, ageing=age, terminal_tracking=phi_e,
                       terminal_degradation=phi_d, Q_life=float(config.weights.Q_life))

    def thinned(self, stride: int) -> Trace:
        """Every ``stride``-th state and reference of the episode (what a plot of it draws), as a
        :class:`Trace` that no longer holds the whole trajectory."""
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        return Trace(Z=self.Z[::stride].copy(), r=self.r[::stride].copy(), stride=stride, length=int(self.Z.shape[0]))


@dataclass
class Trace:
    """An episode thinned for a plot (:meth:`Episode.thinned`).

    Attributes:
        Z: the states ``z_0, z_s, z_2s …`` (about length / s, 6), ``s = stride``.
        r: the references ``r_0, r_s …`` of the whole episode (``r_0 … r_N`` thinned).
        stride: ``s``. length: the states of the episode it was thinned from (T + 1).
    """

    Z: np.ndarray
    r: np.ndarray
    stride: int
    length: int


#: Set to ``0`` to step every row in the Python loop (the default runs the affine policies' rows,
#: :attr:`RowController` ``compilable``, in the compiled episode loop): :func:`simulate`'s ``compiled``.
COMPILED_ENV = "EMA_COMPILED_ROLLOUTS"


def _use_compiled(compiled: bool | None) -> bool:
    if compiled is not None:
        return bool(compiled)
    return os.environ.get(COMPILED_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


def _compilable(c: RowController) -> bool:
    """Whether the compiled loop can run ``c``'s rows: an affine law on the state
    (``compilable``: ``affine_law()``) or a network of the observation (``compilable_network``:
    ``network_policy(obs)``, a trained agent's actor)."""
    return bool(getattr(c, "compilable", False) or getattr(c, "compilable_network", False))


def runs_compiled(controller: RowController, compiled: bool | None = None) -> bool:
    """Whether :func:`simulate` (with the same ``compiled``) runs ``controller``'s rows in the
    compiled episode loop rather than the Python loop."""
    return _use_compiled(compiled) and _compilable(controller)


#: The rows of a compiled rollout run in chunks whose trajectory buffers (states, inputs and cost
#: terms of every sample) take at most about this many bytes (at least one row per chunk): a long
#: episode's rows do not all hold their trajectories at once (:func:`simulate`'s ``on_episode``).
CHUNK_BYTES = 64 * 2**20


def _chunk_rows(rows: int, steps: int) -> int:
    """Rows per chunk of a compiled rollout of ``steps`` samples (:data:`CHUNK_BYTES`; at least one)."""
    per_row = 8 * (6 * (steps + 1) + 6 * steps)  # Z (6 per state), U and the five terms per sample
    return min(rows, max(1, CHUNK_BYTES // per_row))


def _seeded_core(config: EnvConfig, seeds: Sequence[int]) -> tuple[BatchedEMA, list[np.ndarray]]:
    """A batched simulator of ``len(seeds)`` rows, row ``i`` reset with ``seeds[i]``, and the rows'
    references ``r_0 … r_N``."""
    core = BatchedEMA(config, len(seeds))
    for i, s in enumerate(seeds):
        core.seed(i, s)
        core.reset_env(i)
    return core, [core.reference(i)[: config.episode_steps + 1] for i in range(len(seeds))]


def simulate(
    config: EnvConfig,
    seeds: int | Sequence[int],
    controllers: Sequence[RowController],
    progress: Callable[[int], object] | None = None,
    compiled: bool | None = None,
    on_episode: Callable[[int, Episode], Any] | None = None,
) -> list[Any]:
    """Run ``sum(c.rows)`` episodes of ``config`` in lock-step (module docstring).

    The rows of a controller that is ``compilable`` (an affine law on the state, e.g.
    :class:`~train.evaluation.policies.AnalyticRows` without an estimator) run the whole episode in
    one compiled loop of the env's step (:func:`ema_env.batched.run_affine`); the others are
    stepped together in Python, one batched step per sample. Rows are independent: the episodes
    are those of the Python loop (to the rounding of the law's dot products).

    Args:
        seeds: one seed for every row, or one per row.
        controllers: their rows are consecutive, in this order.
        progress: called with a number of steps done, about 100 times per run (once for a run of
            compiled rows only).
        compiled: run compilable controllers in the compiled loop; ``False`` steps every row in
            Python. Default: on unless the environment variable ``EMA_COMPILED_ROLLOUTS`` is ``0``.
        on_episode: called as ``on_episode(row, episode)`` as soon as a row's episode is complete
            (the compiled rows chunk by chunk, :data:`CHUNK_BYTES`; the Python loop's at its end);
            what it returns takes the episode's place in the list returned (e.g. its metrics, or
            ``None``), so that a run of many long rows need not hold all their trajectories.

    Returns:
        One :class:`Episode` per row, in row order (or what ``on_episode`` returned for it).
    """
    n = int(sum(c.rows for c in controllers))
    if n < 1:
        raise ValueError("simulate needs at least one row")
    row_seeds = [int(seeds)] * n if isinstance(seeds, (int, np.integer)) else [int(s) for s in seeds]
    if len(row_seeds) != n:
        raise ValueError(f"seeds: {len(row_seeds)} given for {n} rows")
    bounds = np.cumsum([0] + [c.rows for c in controllers])
    fast = _use_compiled(compiled)
    in_loop = [j for j, c in enumerate(controllers) if not (fast and _compilable(c))]
    # one simulator per compiled controller, one for the rows stepped in Python
    cores: dict[int, tuple[BatchedEMA, list[np.ndarray]]] = {}
    for j in range(len(controllers)):
        if j not in in_loop:
            cores[j] = _seeded_core(config, row_seeds[bounds[j] : bounds[j + 1]])
    loop_rows = [i for j in in_loop for i in range(bounds[j], bounds[j + 1])]
    loop_core = _seeded_core(config, [row_seeds[i] for i in loop_rows]) if loop_rows else None
    offset = 0
    for j, c in enumerate(controllers):  # episodes begin, in controller order
        if j in cores:
            c.start(cores[j][1])
        else:
            c.start(loop_core[1][offset : offset + c.rows])
            offset += c.rows
    episodes: list[Any] = [None] * n

    def finish(row: int, ep: Episode) -> None:
        episodes[row] = ep if on_episode is None else on_episode(row, ep)

    done = 0
    for j, (core, refs) in cores.items():
        c = controllers[j]
        for first, out in _compiled_chunks(c, core):
            done = max(done, int(out.steps.max()))
            for r in range(out.steps.size):
                row = bounds[j] + first + r
                finish(row, _affine_episode(out, r, refs[first + r], row_seeds[row], config.episode_steps))
            del out  # (the chunk's buffers go with its last episode's arrays)
    if loop_core is not None:
        eps = _python_loop(config, loop_core[0], loop_core[1], [controllers[j] for j in in_loop],
                           [row_seeds[i] for i in loop_rows], progress)
        for i, ep in zip(loop_rows, eps):
            finish(i, ep)
    elif progress is not None and done:
        progress(done)
    return episodes


def _compiled_chunks(c: RowController, core: BatchedEMA) -> Iterator[tuple[int, AffineRollout]]:
    """The compiled rollout of ``c``'s rows on ``core``: ``(first row, its chunk's rollout)``, the
    rows of an affine law in chunks of :func:`_chunk_rows` (each row's episode is the same in any
    chunk: the rows are independent), a network policy's rows at once."""
    if not getattr(c, "compilable", False):
        yield 0, run_network_policy(core, **c.network_policy(core.observe()))
        return
    K, f, Kw = c.affine_law()
    full = bool(getattr(c, "full_information", False))
    size = _chunk_rows(core.n, core.N - int(core.k.min()))
    if size >= core.n:
        yield 0, run_affine(core, K, f, Kw, full_information=full)
        return
    for first in range(0, core.n, size):
        rows = np.arange(first, min(first + size, core.n))
        yield first, run_affine(core, K, f[first : rows[-1] + 1], Kw, rows=rows, gain_rows=rows,
                                full_information=full)


def _affine_episode(out: AffineRollout, j: int, ref: np.ndarray, seed: int, N: int) -> Episode:
    """Row ``j`` of a compiled rollout as an :class:`Episode`."""
    T = int(out.steps[j])

    def column(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a[:T, j])

    return Episode(
        Z=np.ascontiguousarray(out.Z[: T + 1, j]), U=column(out.U), r=ref, tracking=column(out.tracking),
        input=column(out.input), degradation=column(out.degradation), delta_d=column(out.delta_d),
        ageing=column(out.ageing), terminal_tracking=float(out.terminal_tracking[j]),
        terminal_degradation=float(out.terminal_degradation[j]), terminated=bool(T < N), reason=str(out.reason[j]),
        seed=seed, Q_life=out.Q_life,
    )


def _python_loop(config: EnvConfig, core: BatchedEMA, refs: list[np.ndarray], controllers: Sequence[RowController],
                 row_seeds: list[int], progress: Callable[[int], object] | None) -> list[Episode]:
    """The rows of ``controllers`` (started) on ``core`` (reset), one batched step per sample."""
    n = core.n
    N = config.episode_steps
    bounds = np.cumsum([0] + [c.rows for c in controllers])
    Z = np.empty((N + 1, n, 6))
    U = np.zeros((N, n))
    terms = {key: np.zeros((n, N)) for key in ("tracking_cost", "input_cost", "degradation_cost", "delta_d", "ageing")}
    phi = np.zeros((2, n))
    Z[0] = core.z
    T = np.full(n, N)
    reasons = [""] * n
    alive = np.ones(n, dtype=bool)
    a = np.zeros(n)
    tick = max(1, N // 100)
    cast = any(c.needs_env_observation for c in controllers)
    oracle = [getattr(c, "full_information", False) for c in controllers]
    recorded = [(terms[key], key) for key in terms]
    everyone = True  # no row has ended yet (the common case: one array product per step)
    for k in range(N):
        obs64 = core.observe64()
        obs = core.observe() if cast else obs64
        state64 = core.state_observation64() if any(oracle) else None
        for j, c in enumerate(controllers):
            s = slice(bounds[j], bounds[j + 1])
            a[s] = c.act(k, state64[s] if oracle[j] else obs64[s], obs[s])
        np.clip(a, -1.0, 1.0, out=a)
        if everyone:
            out = core.step(a)
            U[k] = out["u"]
        else:
            a[~alive] = 0.0
            out = core.step(a, active=alive.copy())
            U[k] = out["u"] * alive
        Z[k + 1] = core.z
        for arr, key in recorded:
            arr[:, k] = out[key]
        if out["terminal_cost"] is not None:
            phi[0] += out["terminal_tracking_cost"]
            phi[1] += out["terminal_degradation_cost"]
        if out["termination_reason"] is not None:
            ended = out["terminated"] & alive
            for i in np.flatnonzero(ended):
                T[i] = k + 1
                reasons[i] = str(out["termination_reason"][i])
            alive &= ~ended
            core.done[~alive] = True
            everyone = bool(alive.all())
            if not alive.any():
                break
        if progress is not None and (k + 1) % tick == 0:
            progress(tick)
    def own(a: np.ndarray) -> np.ndarray:  # a row's samples: a view where contiguous (one row), else a copy
        return np.array(a, copy=not a.flags.c_contiguous)

    return [
        Episode(
            Z=own(Z[: T[i] + 1, i]), U=own(U[: T[i], i]), r=refs[i],
            tracking=own(terms["tracking_cost"][i, : T[i]]), input=own(terms["input_cost"][i, : T[i]]),
            degradation=own(terms["degradation_cost"][i, : T[i]]), delta_d=own(terms["delta_d"][i, : T[i]]),
            ageing=own(terms["ageing"][i, : T[i]]), terminal_tracking=float(phi[0, i]),
            terminal_degradation=float(phi[1, i]), terminated=bool(T[i] < N), reason=reasons[i], seed=row_seeds[i],
            Q_life=float(config.weights.Q_life),
        )
        for i in range(n)
    ]
