"""The batched simulator behind the vector environment and the Stable-Baselines3 adapter.

``BatchedEMA`` advances ``n`` independent episodes of ``EMADegradation-v0`` as one array
operation. It uses the same model (:meth:`EMAModel.step`), cost (:func:`stage_utility`) and
configuration (:class:`EnvConfig`) as the single environment, and the same per-episode draws:
sub-environment ``i`` owns a generator seeded like ``EMADegradationEnv.reset(seed=s_i)``, so a
sub-environment reproduces the single environment's episodes for the same seeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding

from .config import EnvConfig, episode_bytes
from .cost import stage_utility, terminal_cost
from .sensors import SENSOR_NAMES
from .validate import integer, memory

__all__ = ["BatchedEMA", "check_num_envs", "parse_batch_actions"]

REASONS = np.array(["", "envelope", "winding_failure", "non_finite_state"], dtype=object)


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
    the observation (one cast to float32). During a step column 6 takes the input ``u_k``, so
    that one sample of every sub-environment is a single matrix product written straight into
    the second buffer (:meth:`EMAModel.step_stacked`); the two buffers then swap. The buffers
    are column-major, so that each state component is contiguous for the cost and checks.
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
        self._env_bound = config.envelope.copy()
        self._min_bound = float(self._env_bound.min())
        self._d_fail = config.failure_temperature
        self._terminal = config.terminal_cost
        self._limit = config.action_limit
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

    def _ref_at(self, k: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        base = self._ref_base if idx is None else self._ref_base[idx]
        return self._refs_t.ravel()[k * self.n + base]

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
        zero utility. Returns arrays of shape (n,) (``state``: (n, 6), a column-major copy): ``reward``,
        ``terminated``, ``truncated``, ``utility``, its terms, ``delta_d``, ``reference``,
        ``u``, ``action_clipped``, ``step``, ``terminal_cost`` with its terms
        ``terminal_tracking_cost`` and ``terminal_degradation_cost``, and ``termination_reason``
        (an object array of reasons, or ``None`` when no sub-environment terminated).
        """
        if active is None and self.done.any():
            bad = np.flatnonzero(self.done).tolist()
            raise RuntimeError(f"sub-environment(s) {bad[:10]} have no running episode; reset them first")
        w, nxt = self._w, self._w_next
        clipped = np.abs(a) > 1.0
        u = np.minimum(np.maximum(a, -1.0), 1.0) * self._limit
        r_k = w[:, 6].copy()
        if self._proc_t is None:
            w[:, 6] = u
            self.model.step_stacked(w[:, :7], out=nxt[:, :6])
        else:  # the plant gets u + w_k, the winding a disturbance w_d,k (the cost keeps u)
            noise = self._noise_now(self._proc_t, np.minimum(self.k, self.N - 1))
            np.add(u, noise[0], out=w[:, 6])
            self.model.step_stacked(w[:, :7], out=nxt[:, :6])
            nxt[:, 5] += noise[1]
        z, zn = w[:, :6], nxt[:, :6]
        U, e_cost, u_cost, d_cost, dd = stage_utility(self.weights, self.model, z, u, r_k, zn,
                                                      Q1=self._q1 if self._q1_col else None)
        if active is not None:
            off = ~active
            zn[off] = z[off]
            for arr in (U, e_cost, u_cost, d_cost, dd):
                arr[off] = 0.0
            self.k += active
            self._in_step = None
        else:
            self.k += 1
        if self._cols.size == 1:
            nxt[:, 6] = self._ref_at(self.k)
        else:
            nxt[:, 6 : 6 + self._cols.size] = self._refs_t.ravel()[(self.k * self.n + self._ref_base)[:, None]
                                                                   + self._cols * self.n]
        if self._q1_col:
            nxt[:, -1] = w[:, -1]
        if active is not None:
            w[off, 6] = r_k[off]
            nxt[off, 6:] = w[off, 6:]
        self._w, self._w_next = nxt, w
        terminated = np.zeros(self.n, dtype=bool)
        reason = None
        m = self._min_bound
        if not (zn.max() <= m and -zn.min() <= m):  # cheap sufficient test first (NaN fails it)
            terminated = ~(np.abs(zn) <= self._env_bound).all(axis=1)
            finite = np.isfinite(zn).all(axis=1)
            code = np.zeros(self.n, dtype=np.int8)
            code[terminated] = 1
            code[terminated & (zn[:, 5] > self._d_fail)] = 2
            code[terminated & ~finite] = 3
            reason = REASONS[code]
        truncated = self.k >= self.N
        if active is not None:
            terminated &= active
            truncated &= active
        reward = -U
        phi = phi_tracking = phi_degradation = None
        if self._terminal:
            last = truncated & ~terminated
            if last.any():
                phi, phi_tracking, phi_degradation = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
                idx = np.flatnonzero(last)
                terms = terminal_cost(self.weights, self.model, zn[idx], self._ref_at(self.k[idx], idx),
                                      P_N=self._q1[idx] if self.config.terminal_follows_q1 else None)
                phi[idx], phi_tracking[idx], phi_degradation[idx] = terms[:3]
                reward = reward - phi
        self.done |= terminated | truncated
        return {
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "state": zn.copy(order="K"),
            "utility": U,
            "tracking_cost": e_cost,
            "input_cost": u_cost,
            "degradation_cost": d_cost,
            "delta_d": dd,
            "reference": r_k,
            "u": u,
            "action_clipped": clipped,
            "step": self.k.copy(),
            "terminal_cost": phi,  # None when no episode ended with a terminal cost
            "terminal_tracking_cost": phi_tracking,  # its terms (docs/model.md §2), or None
            "terminal_degradation_cost": phi_degradation,
            "termination_reason": reason,  # None when no sub-environment terminated
        }
