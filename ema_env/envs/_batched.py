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

from ..config import EnvConfig
from ..cost import stage_utility, terminal_cost

__all__ = ["BatchedEMA", "parse_batch_actions"]

REASONS = np.array(["", "envelope", "winding_failure", "non_finite_state"], dtype=object)


def parse_batch_actions(actions: Any, n: int) -> np.ndarray:
    """Normalised actions as float64 of shape (n,); raises ``ValueError`` naming the shape."""
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"actions must be an array of shape ({n}, 1), got {actions!r}") from None
    if a.shape == (n, 1):
        a = a[:, 0]
    elif a.shape != (n,):
        raise ValueError(f"actions must have shape ({n}, 1) (or ({n},)), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a)).tolist()
        raise ValueError(f"actions must be finite; sub-environment(s) {bad[:10]} got NaN or inf")
    return a


class BatchedEMA:
    """State, references and generators of ``num_envs`` episodes, stepped together."""

    def __init__(self, config: EnvConfig, num_envs: int) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = config
        self.model = config.model
        self.weights = config.weights
        self.n = int(num_envs)
        N, H = config.episode_steps, config.preview_steps
        self.N = N
        self.z = np.zeros((self.n, 6))
        self.k = np.zeros(self.n, dtype=np.int64)
        self.refs = np.zeros((self.n, N + 1 + H))
        self.rngs: list[np.random.Generator | None] = [None] * self.n
        self.done = np.ones(self.n, dtype=bool)  # no episode running before reset
        self.started = np.zeros(self.n, dtype=bool)
        self._cols = np.arange(H + 1)
        self._rows = np.arange(self.n)
        self._env_bound = config.envelope.copy()
        self._d_fail = config.failure_temperature

    # ---------------------------------------------------------------- resets
    def seed(self, i: int, seed: int | None) -> None:
        self.rngs[i], _ = seeding.np_random(seed)

    def reset_env(self, i: int, options: dict[str, Any] | None = None) -> None:
        """Start a new episode in sub-environment ``i`` (reference first, then ``z_0``)."""
        if self.rngs[i] is None:
            self.seed(i, None)
        rng = self.rngs[i]
        self.refs[i] = self.config.draw_reference(rng)
        self.z[i] = self.config.draw_initial_state(rng, options)
        self.k[i] = 0
        self.done[i] = False
        self.started[i] = True

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Observations ``[z, r_k … r_{k+H}]`` of the sub-environments ``idx`` (all by default)."""
        if idx is None:
            z, k, refs = self.z, self.k, self.refs
        else:
            z, k, refs = self.z[idx], self.k[idx], self.refs[idx]
        obs = np.empty((z.shape[0], self.config.obs_dim), dtype=self.config.observation_dtype)
        obs[:, :6] = z
        obs[:, 6:] = np.take_along_axis(refs, k[:, None] + self._cols, axis=1)
        return obs

    def reset_info(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "state": self.z[idx].copy(),
            "reference": self.refs[idx, 0].copy(),
            "step": self.k[idx].copy(),
        }

    # ---------------------------------------------------------------- step
    def step(self, a: np.ndarray, active: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance the ``active`` sub-environments (all by default) by one sample.

        ``a``: parsed normalised actions, shape (n,). Inactive rows keep their state and get
        zero utility. Returns arrays of shape (n,) (``state``: (n, 6)): ``reward``,
        ``terminated``, ``truncated``, ``utility``, its terms, ``delta_d``, ``reference``,
        ``u``, ``action_clipped``, ``step``, ``terminal_cost`` and ``termination_reason``.
        """
        if active is None:
            if np.any(self.done):
                bad = np.flatnonzero(self.done).tolist()
                raise RuntimeError(
                    f"sub-environment(s) {bad[:10]} have no running episode; reset them first"
                )
        clipped = (a < -1.0) | (a > 1.0)
        u = np.clip(a, -1.0, 1.0) * self.config.action_limit
        z = self.z
        r_k = self.refs[self._rows, self.k]
        zn = self.model.step(z, u)
        U, e_cost, u_cost, d_cost, dd = stage_utility(self.weights, self.model, z, u, r_k, zn)
        if active is not None:
            zn = np.where(active[:, None], zn, z)
            off = ~active
            for arr in (U, e_cost, u_cost, d_cost, dd):
                arr[off] = 0.0
            self.k += active
        else:
            self.k += 1
        self.z = zn
        inside = np.all(np.abs(zn) <= self._env_bound, axis=1)
        terminated = ~inside
        reason = np.zeros(self.n, dtype=np.int8)
        if np.any(terminated):
            finite = np.all(np.isfinite(zn), axis=1)
            reason[terminated] = 1
            reason[terminated & (zn[:, 5] > self._d_fail)] = 2
            reason[terminated & ~finite] = 3
        truncated = self.k >= self.N
        if active is not None:
            terminated &= active
            truncated &= active
        reward = -U
        phi = np.zeros(self.n)
        if self.config.terminal_cost:
            last = truncated & ~terminated
            if np.any(last):
                idx = np.flatnonzero(last)
                phi[idx] = terminal_cost(self.weights, self.model, zn[idx], self.refs[idx, self.k[idx]])
                reward = reward - phi
        self.done |= terminated | truncated
        return {
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "state": zn.copy(),
            "utility": U,
            "tracking_cost": e_cost,
            "input_cost": u_cost,
            "degradation_cost": d_cost,
            "delta_d": dd,
            "reference": r_k,
            "u": u,
            "action_clipped": clipped,
            "step": self.k.copy(),
            "terminal_cost": phi,
            "termination_reason": REASONS[reason],
        }
