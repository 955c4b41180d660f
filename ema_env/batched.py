"""The batched simulator behind the vector environment and the Stable-Baselines3 adapter.

``BatchedEMA`` advances ``n`` independent episodes of ``EMADegradation-v0`` in one compiled call
(:mod:`ema_env._kernels`). It computes the model (:meth:`EMAModel.step_stacked`) and the cost
(:func:`ema_env.cost.stage_utility`) of the single environment with the same arithmetic, for the
same configuration (:class:`EnvConfig`), and makes the same per-episode draws:
sub-environment ``i`` owns a generator seeded like ``EMADegradationEnv.reset(seed=s_i)``, so a
sub-environment reproduces the single environment's episodes for the same seeds.
:func:`run_affine` runs rows under affine laws for whole episodes in one compiled loop of the same
step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from . import _kernels
from .config import EnvConfig, episode_bytes
from .sensors import SENSOR_NAMES
from .validate import integer, memory

__all__ = ["AffineRollout", "BatchedEMA", "check_num_envs", "parse_batch_actions", "run_affine", "run_linear_policy", "run_network_policy"]

REASONS = np.array(["", "envelope", "winding_failure", "non_finite_state"], dtype=object)
_ALL = np.zeros(0, dtype=np.bool_)  # the kernels' "every row is active"


def parse_batch_actions(actions: Any, n: int) -> np.ndarray:
    """Normalised actions as float64 of shape (n,); raises ``ValueError`` naming the shape (and
    for strings, booleans, complex numbers or objects)."""
    raw = None if isinstance(actions, (str, bytes)) else np.asarray(actions)
    if raw is None or raw.dtype.kind not in "iuf":
        raise ValueError(f"actions must be a real array of shape ({n}, 1), got {actions!r}")
    a = raw.astype(np.float64, copy=False)
    if a.shape == (n, 1):
        a = a[:, 0]
    elif a.shape != (n,):
        raise ValueError(f"actions must have shape ({n}, 1) (or ({n},)), got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a)).tolist()
        raise ValueError(f"actions must be finite; sub-environment(s) {bad[:10]} got NaN or inf")
    return a


def check_num_envs(config: EnvConfig, num_envs: Any, name: str = "num_envs") -> int:
    """``num_envs`` as an int ≥ 1 whose episodes fit in memory (``ValueError`` naming ``name``)."""
    num_envs = integer(name, num_envs, minimum=1)
    memory(name, num_envs, num_envs * episode_bytes(config.episode_steps, config.preview_steps, config.noise_per_step),
           f"{num_envs} episodes' references, observations and noise")
    return num_envs


class BatchedEMA:
    """State, references and generators of ``num_envs`` episodes, stepped together.

    Layout: a (num_envs, 7 + H) float64 buffer holds ``[z_k, r_k … r_{k+H}]`` per row (and
    ``log10 Q1`` of the episode in a last column with ``q1_range``), which is
    the observation (one cast to float32). A step is one call of the compiled
    :func:`ema_env._kernels.step_rows`, which writes every row's next state and window into the
    second buffer (the arithmetic of :meth:`EMAModel.step_stacked` and
    :func:`ema_env.cost.stage_utility`); the two buffers then swap. The buffers are column-major,
    so that each state component is contiguous for the kernel's loops over the rows.
    """

    def __init__(self, config: EnvConfig, num_envs: int) -> None:
        num_envs = check_num_envs(config, num_envs)
        self.config = config
        self.model = config.model
        self.weights = config.weights
        self.n = int(num_envs)
        N, H = config.episode_steps, config.preview_steps
        self.N = N
        # q1_range: a last column holds log10 Q1 of the row's episode (part of the observation)
        self._q1_col = config.q1_range is not None
        width = 7 + H + (1 if self._q1_col else 0)
        self._w = np.zeros((self.n, width), order="F")
        self._w_next = np.zeros((self.n, width), order="F")
        self._q1 = np.full(self.n, float(config.weights.Q1[0, 0]))
        self.k = np.zeros(self.n, dtype=np.int64)
        # References time-major, (N + 1 + H, n): at a step the sub-environments read nearby
        # memory (their k are mostly equal), not one cache line per row of a (n, L) array.
        self._refs_t = np.zeros((N + 1 + H, self.n))
        self._ref_base = np.arange(self.n)
        self.rngs: list[np.random.Generator | None] = [None] * self.n
        self.done = np.ones(self.n, dtype=bool)  # no episode running before reset
        self._cols = np.arange(H + 1)
        self._obs_dtype = config.observation_dtype
        # observation="output": y = C z + v (the measured components, noise pre-drawn per episode)
        self._output = config.observation == "output"
        self._sidx = [SENSOR_NAMES.index(name) for name in config.sensors]
        p = len(self._sidx)
        # pre-drawn noise, time-major with the rows last: (N + 1, p, n) and (N, 2, n), so that at a
        # step each component is one contiguous slice when the rows' episodes are in step
        self._meas_t = np.zeros((N + 1, p, self.n)) if self._output and np.any(config.sensor_std > 0) else None
        self._proc_t = np.zeros((N, 2, self.n)) if config.process_std > 0 or config.temperature_std > 0 else None
        self._in_step: bool | None = True  # whether all rows are at the same k (None: not known)
        # the compiled step's view of the configuration (ema_env._kernels.plant_arrays)
        self._plant = _kernels.plant_arrays(config)
        # P̄_N per row: the episode's drawn Q1 (the same array) or the weights' P̄_N
        self._pn = self._q1 if config.terminal_follows_q1 else np.full(self.n, float(config.weights.P_N[0, 0]))
        self._proc_k = self._proc_t if self._proc_t is not None else np.zeros((0, 2, 1))

    @property
    def z(self) -> np.ndarray:
        """Current states, shape (n, 6) (a view)."""
        return self._w[:, :6]

    # ---------------------------------------------------------------- resets
    def seed(self, i: int, seed: int | None) -> None:
        self.rngs[i], _ = seeding.np_random(seed)

    def reset_env(self, i: int, options: dict[str, Any] | None = None) -> None:
        """Start a new episode in sub-environment ``i`` (reference first, then ``z_0``)."""
        if self.rngs[i] is None:
            self.seed(i, None)
        rng = self.rngs[i]
        ref = self.config.draw_reference(rng)
        self._refs_t[:, i] = ref
        self._w[i, :6] = self.config.draw_initial_state(rng, options)
        self._w[i, 6 : 7 + self._cols.size - 1] = ref[: self._cols.size]
        if self._meas_t is not None or self._proc_t is not None:
            meas, proc = self.config.draw_noise(rng)
            if meas is not None:
                self._meas_t[:, :, i] = meas
            if proc is not None:
                self._proc_t[:, :, i] = proc
        if self._q1_col:
            self._q1[i] = self.config.draw_q1(rng)
            self._w[i, -1] = np.log10(self._q1[i])
        self.k[i] = 0
        self.done[i] = False
        self._in_step = None

    def reference(self, i: int) -> np.ndarray:
        """Reference samples ``r_0 … r_{N+H}`` of sub-environment ``i`` (a copy)."""
        return self._refs_t[:, i].copy()

    def state_observation64(self) -> np.ndarray:
        """``[z, r_k … r_{k+H}]`` of all sub-environments in float64 whatever the observation (a
        read-only view of the state buffer, valid until the next :meth:`step`): what a
        full-information reference controller sees."""
        view = self._w.view()
        view.setflags(write=False)
        return view

    def observe64(self) -> np.ndarray:
        """Observations of all sub-environments in float64, shape (n, obs_dim):
        ``[z, r_k … r_{k+H}]`` (a read-only view of the state buffer, valid until the next
        :meth:`step`) or, with ``observation="output"``, ``[y_k, r_k … r_{k+H}]``,
        ``y_k = C z_k + v_k`` (a new array)."""
        if not self._output:
            view = self._w.view()
            view.setflags(write=False)
            return view
        return self._output_observation(np.float64)

    def _noise_now(self, table: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The rows' samples ``table[k_i, :, i]`` as (components, n): a slice when every row is
        at the same step (known without a scan after the first check), else a gather."""
        if self._in_step is None:
            self._in_step = bool((self.k == self.k[0]).all())
        if self._in_step:
            return table[int(k[0])]
        comp, n = table.shape[1], self.n
        flat = table.reshape(-1)
        return flat[(k * comp * n + self._ref_base)[None, :] + (np.arange(comp) * n)[:, None]]

    def _output_observation(self, dtype: Any) -> np.ndarray:
        """``[y_k, r_k … r_{k+H}]`` of every row, written once into a new ``dtype`` array."""
        p = len(self._sidx)
        out = np.empty((self.n, p + self._w.shape[1] - 6), dtype=dtype)
        noise = None if self._meas_t is None else self._noise_now(self._meas_t, self.k)
        for j, s in enumerate(self._sidx):
            if noise is None:
                out[:, j] = self._w[:, s]
            else:
                np.add(self._w[:, s], noise[j], out=out[:, j])
        out[:, p:] = self._w[:, 6:]
        return out

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Observations (as :meth:`observe64`) of the sub-environments ``idx`` (all by default), in
        the configuration's observation dtype."""
        if not self._output:
            w = self._w if idx is None else self._w[idx]
            return w.astype(self._obs_dtype, order="C")
        obs = self._output_observation(self._obs_dtype)
        return obs if idx is None else obs[idx]

    def reset_info(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        info = {
            "state": self._w[idx, :6].copy(),
            "reference": self._refs_t[0, idx].copy(),
            "step": self.k[idx].copy(),
        }
        if self._q1_col:
            info["Q1"] = self._q1[idx].copy()
        return info

    # ---------------------------------------------------------------- step
    def step(self, a: np.ndarray, active: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance the ``active`` sub-environments (all by default) by one sample.

        ``a``: parsed normalised actions, shape (n,). Inactive rows keep their state and get
        zero utility. Returns arrays of shape (n,) (``state``: (n, 6), a copy): ``reward``,
        ``terminated``, ``truncated``, ``utility``, its terms (with ``ageing_cost``), ``delta_d``,
        ``ageing`` (``Δa_k``), ``reference``,
        ``u``, ``action_clipped``, ``step``, ``terminal_cost`` with its terms
        ``terminal_tracking_cost`` and ``terminal_degradation_cost`` (``None`` when no
        sub-environment ended with a terminal cost), and ``termination_reason`` (an object array of
        reasons, or ``None`` when no state left the envelope).

        The sample is computed by the compiled :func:`ema_env._kernels.step_rows` (dynamics, cost,
        clipping, termination and the next reference window of every row in one call).
        """
        if active is None and self.done.any():
            bad = np.flatnonzero(self.done).tolist()
            raise RuntimeError(f"sub-environment(s) {bad[:10]} have no running episode; reset them first")
        n = self.n
        a = np.ascontiguousarray(a, dtype=np.float64)
        if active is None:
            act = _ALL
        else:
            act = np.ascontiguousarray(active, dtype=np.bool_)
            self._in_step = None
        fout = np.empty((_kernels.N_FLOAT_OUT, n))
        bout = np.empty((_kernels.N_BOOL_OUT, n), dtype=np.bool_)
        code = np.empty(n, dtype=np.int8)
        state = np.empty((n, 6))  # (row-major, as the compiled rollouts pass it: one specialisation of step_rows)
        any_code, any_last = _kernels.step_rows(a, act, self._w.T, self._w_next.T, self.k, self._refs_t, self._q1,
                                                self._pn, self._proc_k, *self._plant, state, fout, bout, code)
        self._w, self._w_next = self._w_next, self._w
        terminated, truncated = bout[_kernels.B_TERMINATED], bout[_kernels.B_TRUNCATED]
        self.done |= terminated
        self.done |= truncated
        return {
            "reward": fout[_kernels.F_REWARD],
            "terminated": terminated,
            "truncated": truncated,
            "state": state,
            "utility": fout[_kernels.F_UTILITY],
            "tracking_cost": fout[_kernels.F_TRACKING],
            "input_cost": fout[_kernels.F_INPUT],
            "degradation_cost": fout[_kernels.F_DEGRADATION],
            "delta_d": fout[_kernels.F_DELTA_D],
            "ageing": fout[_kernels.F_AGEING],
            "ageing_cost": fout[_kernels.F_AGEING_COST],
            "reference": fout[_kernels.F_REFERENCE],
            "u": fout[_kernels.F_U],
            "action_clipped": bout[_kernels.B_CLIPPED],
            "step": self.k.copy(),
            "terminal_cost": fout[_kernels.F_PHI] if any_last else None,  # None when no episode ended with one
            "terminal_tracking_cost": fout[_kernels.F_PHI_E] if any_last else None,  # its terms (docs/model.md §2)
            "terminal_degradation_cost": fout[_kernels.F_PHI_D] if any_last else None,
            "termination_reason": REASONS[code] if any_code else None,  # None when no state left the envelope
        }


@dataclass
class AffineRollout:
    """The samples :func:`run_affine` took, time-major, for the rows it ran (in the order given).

    Attributes:
        Z: states (T + 1, m, 6): ``Z[0]`` the rows' states at the call, ``Z[t]`` after ``t`` samples
            (a stopped row keeps its last state).
        U: inputs in rad (T, m) (zero after a row stopped).
        tracking, input, degradation, delta_d, ageing: the terms of ``U_k``, ``Δd_k`` and the ageing
            ``Δa_k`` (T, m), as the env's ``info`` reports them (zero after a row stopped).
        terminal_tracking, terminal_degradation: the terms of ``Φ_N`` per row (m,) (zero without a
            terminal cost, or for a row that terminated or did not reach ``N``).
        steps: samples each row took (m,). reason: why each row terminated (m,) (``""``: it did
            not).
    """

    Z: np.ndarray
    U: np.ndarray
    tracking: np.ndarray
    input: np.ndarray
    degradation: np.ndarray
    delta_d: np.ndarray
    ageing: np.ndarray
    terminal_tracking: np.ndarray
    terminal_degradation: np.ndarray
    steps: np.ndarray
    reason: np.ndarray
    Q_life: float = 0.0

    @property
    def J(self) -> np.ndarray:
        """``J = Σ U_k + Φ_N`` of each row (m,) (with ``Q_life · Σ Δa_k`` when ``Q_life > 0``)."""
        J = (self.tracking.sum(axis=0) + self.input.sum(axis=0) + self.degradation.sum(axis=0)
             + self.terminal_tracking + self.terminal_degradation)
        if self.Q_life > 0.0:
            J = J + self.Q_life * self.ageing.sum(axis=0)
        return J


def _check_running(core: BatchedEMA, idx: np.ndarray) -> None:
    """``ValueError`` naming the rows ``idx`` of ``core`` that have no running episode."""
    if core.done[idx].any():
        bad = idx[core.done[idx]].tolist()
        raise ValueError(f"rows {bad[:10]} have no running episode; reset them first")


def _gain_rows(gain_rows: Any, m: int, G: int) -> np.ndarray:
    """The (m,) row of the gain tables each rolled-out row uses (default: ``arange(m)``)."""
    g = np.arange(m) if gain_rows is None else np.asarray(gain_rows, dtype=np.int64).reshape(-1)
    if g.shape != (m,) or (m and (g.min() < 0 or g.max() >= G)):
        raise ValueError(f"gain_rows must be ({m},) indices in [0, {G}), got {gain_rows!r}")
    return g


def _samples(core: BatchedEMA, k0: np.ndarray, steps: int | None) -> int:
    """Samples a rollout takes from steps ``k0``: until the earliest row reaches ``N``, at most ``steps``."""
    T = int(core.N - k0.min())
    return T if steps is None else min(integer("steps", steps, minimum=0), T)


def _rollout_outputs(T: int, m: int) -> tuple[np.ndarray, ...]:
    """The output arrays the rollout kernels fill for ``T`` samples of ``m`` rows: ``Z``, ``U``,
    ``terms``, ``phi``, ``steps``, ``codes`` (:func:`ema_env._kernels.affine_rollout`)."""
    return (np.empty((T + 1, m, 6)), np.empty((T, m)), np.empty((5, T, m)), np.zeros((2, m)),
            np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int8))


def _rollout_result(out: tuple[np.ndarray, ...], t: int, q_life: float) -> AffineRollout:
    """The :class:`AffineRollout` of the ``t`` samples a rollout kernel wrote into ``out``."""
    Z, U, terms, phi, taken, codes = out
    return AffineRollout(Z=Z[: t + 1], U=U[:t], tracking=terms[0, :t], input=terms[1, :t], degradation=terms[2, :t],
                         delta_d=terms[3, :t], ageing=terms[4, :t], terminal_tracking=phi[0],
                         terminal_degradation=phi[1], steps=taken, reason=REASONS[codes].astype(str),
                         Q_life=q_life)


def run_affine(core: BatchedEMA, K: Any, f: Any, Kw: Any = None, *, rows: Any = None, gain_rows: Any = None,
               steps: int | None = None, action_dtype: Any = np.float64,
               full_information: bool = False) -> AffineRollout:
    """Run rows of ``core`` under affine laws in one compiled loop (:func:`ema_env._kernels.affine_rollout`).

    Row ``j`` (``rows[j]`` of ``core``) acts at each sample by the law of
    :class:`controllers.law.FeedbackLaw` on its state and observed reference window
    ``w = [r_k … r_{k+W−1}]``, normalised as a policy's action:

        a_j = (f[j, k] − K[g, k]·z_j − Kw[g]·w) / action_limit,   g = gain_rows[j],

    and the env clips it to [-1, 1] (each sample is :meth:`BatchedEMA.step`'s kernel, so the numbers
    are the env's). A row stops when it terminates or reaches ``N`` (with its terminal cost, if
    configured); the others go on. ``core``'s rows are left at their final state and step (``done``
    where they ended), as if stepped one sample at a time.

    Args:
        core: a batched simulator whose rows ``rows`` are running (reset).
        K: gains (G, NK, 6); NK = 1: constant (an infinite-horizon law), else indexed by the row's
            step ``k`` (NK ≥ the steps the rows take). ``FeedbackLaw.K`` is (m, N, 6).
        f: feed-forward (m, Nf) in rad, one per row; Nf = 1: constant, else indexed by ``k``.
        Kw: gains on the reference window (G, W), W ≤ preview_steps + 1 (default: none).
        rows: the rows of ``core`` to run (default: all), distinct.
        gain_rows: (m,) the row of ``K``/``Kw`` each row uses (default: ``arange(m)``).
        steps: at most this many samples (default: until every row has ended).
        action_dtype: ``np.float32`` rounds each normalised action to float32, as an SB3-style
            ``predict`` returns it (``controllers.LQTPolicy``); default float64, as the rollout
            engine passes them.
        full_information: the law reads the state also where the env shows ``y``
            (``observation="output"``): a full-information reference.

    Returns:
        An :class:`AffineRollout` of the samples taken.

    Raises:
        ValueError: shapes that disagree (naming the argument and the shape it needs), a row
            without a running episode, a table shorter than the steps to take, ``action_dtype``
            other than float32/float64, or a configuration that observes ``y`` rather than the
            state (``observation="output"``: the law acts on the state here) unless
            ``full_information``.
    """
    if core.config.observation == "output" and not full_information:
        raise ValueError("run_affine: the law acts on the state; observation='output' needs an estimator "
                         "(step such policies through the env)")
    dtype = np.dtype(action_dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"action_dtype must be float32 or float64, got {action_dtype!r}")
    idx = np.arange(core.n) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
    m = idx.size
    if m == 0 or idx.min() < 0 or idx.max() >= core.n or np.unique(idx).size != m:
        raise ValueError(f"rows must be distinct indices in [0, {core.n}), got {rows!r}")
    _check_running(core, idx)
    K = np.ascontiguousarray(K, dtype=np.float64)
    G = K.shape[0] if K.ndim == 3 else 0
    if K.ndim != 3 or K.shape[2] != 6 or G == 0 or K.shape[1] == 0:
        raise ValueError(f"K must have shape (G, NK, 6), got {K.shape}")
    f = np.ascontiguousarray(f, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] != m or f.shape[1] == 0:
        raise ValueError(f"f must have shape ({m}, Nf), one row per row run, got {f.shape}")
    W_max = core.config.preview_steps + 1
    Kw = np.zeros((G, 0)) if Kw is None else np.ascontiguousarray(Kw, dtype=np.float64)
    if Kw.ndim != 2 or Kw.shape[0] != G or Kw.shape[1] > W_max:
        raise ValueError(f"Kw must have shape ({G}, W) with W <= preview_steps + 1 = {W_max}, got {Kw.shape}")
    g = _gain_rows(gain_rows, m, G)
    k0 = core.k[idx].copy()
    T = _samples(core, k0, steps)
    last = int(k0.max()) + T  # one past the last step any row can reach
    for name, table in (("K", K), ("f", f)):
        if table.shape[1] != 1 and table.shape[1] < min(last, core.N):
            raise ValueError(f"{name} covers {table.shape[1]} steps; the rows reach step {min(last, core.N) - 1}")
    every = rows is None
    w = np.asfortranarray(core._w[idx])
    nxt = np.zeros_like(w, order="F")
    k = k0.copy()
    refs_t = core._refs_t if every else np.ascontiguousarray(core._refs_t[:, idx])
    q1 = core._q1[idx].copy()
    pn = core._pn[idx].copy()
    proc = core._proc_k if core._proc_t is None or every else np.ascontiguousarray(core._proc_t[:, :, idx])
    out = _rollout_outputs(T, m)
    t = _kernels.affine_rollout(w.T, nxt.T, k, refs_t, q1, pn, proc, *core._plant, K, g, f, Kw, T,
                                dtype == np.float32, *out)
    core._w[idx] = w
    core.k[idx] = k
    core.done[idx] |= (out[-1] > 0) | (k >= core.N)  # (out[-1]: the termination codes)
    core._in_step = None
    return _rollout_result(out, t, float(core.weights.Q_life))


POSTS = {"none": _kernels.POST_NONE, "clip": _kernels.POST_CLIP, "tanh": _kernels.POST_TANH}
#: The activations of a layer of :func:`run_network_policy`.
ACTIVATIONS = {"none": _kernels.ACT_NONE, "relu": _kernels.ACT_RELU, "tanh": _kernels.ACT_TANH}


def run_network_policy(core: BatchedEMA, layers: Sequence[tuple[Any, Any, str]], *, gain_rows: Any = None,
                       mean: Any = None, std: Any = None, clip_obs: float = np.inf, post: str = "none",
                       low: float = -1.0, high: float = 1.0, round_obs: bool = True,
                       steps: int | None = None) -> AffineRollout:
    """Run every row of ``core`` for whole episodes under a feed-forward network on its observation,
    in one compiled loop of the env's step (:func:`ema_env._kernels.network_policy_rollout`): a
    trained agent's deterministic actor (SB3's MLP actors, ARS, LSPI) as its numpy copy acts,

        x = clip((float32(o) − mean) / std, ±clip_obs),   hˡ⁺¹ = act_l(W_l hˡ + b_l),   a_j = post(h^L),

    ``o = [z, r_k … r_{k+H}(, log10 Q1)]`` the row's observation (the state buffer's row), then
    clipped to [-1, 1] by the env. Each entry of ``W_l hˡ`` is summed from zero in the order of
    its columns, then ``b_l`` is added.

    Args:
        core: a batched simulator whose rows are running (reset); ``observation="state"``.
        layers: ``(W, b, activation)`` per layer: ``W`` (G, out, in) or (out, in), ``b`` (G, out) or
            (out,), ``activation`` one of :data:`ACTIVATIONS`; the first layer's ``in`` is the
            observation's width D, each layer's ``in`` the previous one's ``out``, the last ``out`` 1.
            G weight sets (the same G for every layer; 1 when not given).
        gain_rows: (n,) the weight set each row uses (default: ``arange(n)``; with G = 1, all 0).
        mean, std: (D,) the observation normalisation (default: none); ``clip_obs`` its clip.
        post: "none", "clip" (to ``[low, high]``) or "tanh".
        round_obs: round the observation to float32 first (what SB3 feeds its networks).
        steps: at most this many samples (default: until every row has ended).

    Returns:
        An :class:`AffineRollout` of the samples taken (rows in ``core``'s order).

    Raises:
        ValueError: shapes that disagree (naming the argument and the shape it needs), rows
            without a running episode, an unknown ``post`` or activation, or ``observation="output"``.
    """
    if core.config.observation == "output":
        raise ValueError("run_network_policy: the policy reads the state buffer; observation='output' is not supported")
    if post not in POSTS:
        raise ValueError(f"post must be one of {sorted(POSTS)}, got {post!r}")
    _check_running(core, np.arange(core.n))
    n, D = core.n, core._w.shape[1]
    net, table, G = _network_table(layers, D)
    g = np.zeros(n, dtype=np.int64) if gain_rows is None and G == 1 else _gain_rows(gain_rows, n, G)
    if (mean is None) != (std is None):
        raise ValueError("mean and std go together (the observation normalisation), got one of them")
    mean = np.zeros(0) if mean is None else np.array(mean, dtype=np.float64).reshape(-1)
    std = np.zeros(0) if std is None else np.array(std, dtype=np.float64).reshape(-1)
    if mean.size and (mean.shape != (D,) or std.shape != (D,)):
        raise ValueError(f"mean and std must have shape ({D},), got {mean.shape} and {std.shape}")
    T = _samples(core, core.k, steps)
    out = _rollout_outputs(T, n)
    w = np.asfortranarray(core._w)
    nxt = np.zeros_like(w, order="F")
    t = _kernels.network_policy_rollout(w.T, nxt.T, core.k, core._refs_t, core._q1, core._pn, core._proc_k, *core._plant,
                                        net, table, net.size // G, g, mean, std, float(clip_obs), bool(round_obs),
                                        POSTS[post], float(low), float(high), T, *out)
    core._w = w
    core.done |= (out[-1] > 0) | (core.k >= core.N)  # (out[-1]: the termination codes)
    core._in_step = None
    return _rollout_result(out, t, float(core.weights.Q_life))


def _network_table(layers: Sequence[tuple[Any, Any, str]], D: int) -> tuple[np.ndarray, np.ndarray, int]:
    """``(net, layers table, G)`` of :func:`ema_env._kernels.network_policy_rollout` for ``layers``
    (:func:`run_network_policy`): each weight set's ``W_l`` (row-major) and ``b_l``, layer after
    layer, the sets one after the other."""
    if len(layers) == 0:
        raise ValueError("layers: a network needs at least one (W, b, activation) layer")
    Ws, bs, table, G = [], [], [], None
    width = D
    for ell, layer in enumerate(layers):
        if len(layer) != 3:
            raise ValueError(f"layers[{ell}] must be (W, b, activation), got {len(layer)} items")
        W, b, act = layer
        if act not in ACTIVATIONS:
            raise ValueError(f"layers[{ell}]: activation must be one of {sorted(ACTIVATIONS)}, got {act!r}")
        W = np.asarray(W, dtype=np.float64)
        W = W[None] if W.ndim == 2 else W
        if W.ndim != 3 or W.shape[2] != width or W.shape[0] == 0 or W.shape[1] == 0:
            raise ValueError(f"layers[{ell}]: W must have shape (G, out, {width}) or (out, {width}), got {W.shape}")
        G = W.shape[0] if G is None else G
        if W.shape[0] != G:
            raise ValueError(f"layers[{ell}]: W has {W.shape[0]} weight sets, layer 0 has {G}")
        b = np.asarray(b, dtype=np.float64)
        b = np.broadcast_to(b, (G, W.shape[1])) if b.ndim == 1 else b
        if b.shape != (G, W.shape[1]):
            raise ValueError(f"layers[{ell}]: b must have shape ({G}, {W.shape[1]}) or ({W.shape[1]},), got {b.shape}")
        table.append((width, W.shape[1], ACTIVATIONS[act]))
        Ws.append(W.reshape(G, -1))
        bs.append(b)
        width = W.shape[1]
    if width != 1:
        raise ValueError(f"layers: the last layer must have one output (the action), got {width}")
    parts, offsets, at = [], [], 0
    for W, b in zip(Ws, bs):
        offsets.append((at, at + W.shape[1]))
        at += W.shape[1] + b.shape[1]
        parts += [W, b]
    net = np.ascontiguousarray(np.concatenate(parts, axis=1)).reshape(-1)
    rows = [(i, o, w0, b0, act) for (i, o, act), (w0, b0) in zip(table, offsets)]
    return net, np.array(rows, dtype=np.int64), int(G)


def run_linear_policy(core: BatchedEMA, W: Any, b: Any, *, gain_rows: Any = None, mean: Any = None, std: Any = None,
                      clip_obs: float = np.inf, post: str = "none", low: float = -1.0, high: float = 1.0,
                      round_obs: bool = True, steps: int | None = None) -> AffineRollout:
    """:func:`run_network_policy` with one layer: a linear policy on the observation,

        x = clip((float32(o) − mean) / std, ±clip_obs),   a_j = post(b[g] + W[g]·x),   g = gain_rows[j].

    Args:
        W: (G, D) weights on the observation, D its width. b: (G,) biases.
        The others: :func:`run_network_policy`'s.

    Raises:
        ValueError: as :func:`run_network_policy`.
    """
    D = core._w.shape[1]
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] != D or W.shape[0] == 0:
        raise ValueError(f"W must have shape (G, {D}) (the observation's width), got {W.shape}")
    G = W.shape[0]
    b = np.asarray(b, dtype=np.float64).reshape(-1)
    if b.shape != (G,):
        raise ValueError(f"b must have shape ({G},), got {b.shape}")
    if gain_rows is None:
        gain_rows = np.arange(core.n)
    return run_network_policy(core, [(W[:, None, :], b[:, None], "none")], gain_rows=gain_rows, mean=mean, std=std,
                              clip_obs=clip_obs, post=post, low=low, high=high, round_obs=round_obs, steps=steps)
