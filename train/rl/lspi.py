"""Least-squares policy iteration with a quadratic Q-function: model-free LQR/LQT from data.

Bradtke, Ydstie & Barto, "Adaptive linear quadratic control using policy iteration" (ACC 1994);
Lagoudakis & Parr, "Least-squares policy iteration" (JMLR 2003); for tracking with the reference
window in the state, Kiumarsi et al., "Reinforcement Q-learning for optimal tracking control of
linear discrete-time systems with unknown dynamics" (Automatica 2014) — the model-free
counterpart of the causal LQT (:mod:`controllers.causal`), learnt from transitions and rewards
only: no model, no base controller.

With ``z = [x / s; a; 1]`` (``x`` the observation, ``s`` a fixed per-entry scale measured on the
first batch, ``a`` the env's normalised action) the Q-function of the linear policy ``π`` is
modelled as ``Q^π(x, a) = zᵀ H z`` (``H`` symmetric). One iteration:

1. **Data**: ``n_steps`` steps of every sub-environment with ``a = clip(π(x) + σ ε)``,
   ``ε ~ N(0, I)`` (``σ = exploration_std``), added to a buffer of the last ``buffer_size``
   transitions ``(x, a, c = −r, x', done)``.
2. **Evaluation (LSTD-Q)**: ``H`` from the Bellman equation ``Q^π(x, a) = c + γ Q^π(x', π(x'))`` on
   every transition in the buffer (``Q(x') = 0`` after a termination; a truncation bootstraps),
   i.e. ``(Σ φ (φ − γ φ')ᵀ + λ I) θ = Σ φ c`` with ``φ`` the monomials of ``z zᵀ``,
   ``λ = ridge · tr(·) / dim``, solved in the least-squares sense (minimum norm).
3. **Improvement**: ``π(x) = argmin_a Q(x, a) = −H_aa⁻¹ (H_ax x / s + H_a1)``, an affine policy
   of the observation (kept when ``H_aa`` is not positive definite: the iteration is logged as
   not convex).

For a linear plant with quadratic cost this is Hewer's policy iteration for the discounted LQR
(exact with noise-free data; ``tests/test_baselines.py`` checks it against the DARE). The policy
is sb3-contrib's ``LinearPolicy`` with a bias, on the raw observation (``normalize: false``), so
agents load, evaluate and run through :func:`~train.rl.fast_actor.numpy_actor` as ARS's do.
The buffer is not saved with the model: a resumed run collects its first batch afresh from the
checkpointed policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.ars.policies import ARSLinearPolicy
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from ema_env.validate import integer, non_negative_real, positive_real, real

__all__ = ["LSPI", "quadratic_features", "symmetric_matrix"]


class LSPILinearPolicy(ARSLinearPolicy):
    """sb3-contrib's ``LinearPolicy`` with a bias (``a = W x + b``, clipped to the action space)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        super().__init__(observation_space, action_space, with_bias=True, squash_output=False)


def quadratic_features(Z: np.ndarray) -> np.ndarray:
    """``φ(z)``: the monomials ``z_i z_j`` (``i ≤ j``, off-diagonal ones doubled), so that
    ``zᵀ H z = φ(z) · θ`` with ``θ`` the upper triangle of ``H``. ``Z``: (N, n) → (N, n(n+1)/2)."""
    i, j = np.triu_indices(Z.shape[1])
    return Z[:, i] * Z[:, j] * np.where(i == j, 1.0, 2.0)


def symmetric_matrix(theta: np.ndarray, n: int) -> np.ndarray:
    """The symmetric ``H`` (n, n) whose upper triangle (row-major, :func:`quadratic_features`' order) is ``θ``."""
    H = np.zeros((n, n))
    H[np.triu_indices(n)] = theta
    return H + np.triu(H, 1).T


class LSPI(BaseAlgorithm):
    """Least-squares policy iteration (LSTD-Q) with a quadratic Q-function and an affine policy.

    Args:
        policy: ``"LinearPolicy"`` (the only one).
        env: a VecEnv (or env id) with a ``Box`` observation and action space.
        gamma: discount ``γ`` in (0, 1).
        n_steps: env steps per sub-environment between policy improvements (>= 1).
        exploration_std: ``σ`` of the Gaussian exploration on the normalised action (> 0).
        buffer_size: transitions kept for the evaluation (the latest), >= 1.
        ridge: Tikhonov weight ``λ / (tr / dim)`` of the least-squares evaluation (>= 0).

    Raises:
        ValueError: an argument outside its range.
    """

    policy_aliases = {"LinearPolicy": LSPILinearPolicy}  # noqa: RUF012 - SB3's class attribute

    def __init__(
        self,
        policy: str | type[LSPILinearPolicy],
        env: VecEnv | str,
        gamma: float = 0.99,
        n_steps: int = 1000,
        exploration_std: float = 0.2,
        buffer_size: int = 200_000,
        ridge: float = 1e-8,
        tensorboard_log: str | None = None,
        seed: int | None = None,
        device: th.device | str = "cpu",
        verbose: int = 0,
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(policy, env, learning_rate=0.0, tensorboard_log=tensorboard_log, verbose=verbose,
                         device=device, support_multi_env=True, seed=seed,
                         supported_action_spaces=(spaces.Box,))
        self.gamma = real("gamma", gamma, "a number in (0, 1)")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be a number in (0, 1), got {gamma!r}")
        self.n_steps = integer("n_steps", n_steps, minimum=1)
        self.exploration_std = positive_real("exploration_std", exploration_std)
        self.buffer_size = integer("buffer_size", buffer_size, minimum=1)
        self.ridge = non_negative_real("ridge", ridge)
        self.obs_scale: np.ndarray | None = None
        self.exploration_rng = np.random.default_rng(seed)
        self.buffer: tuple[np.ndarray, ...] | None = None  # (X, A, C, X', terminated), the latest transitions
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(self.observation_space, self.action_space)
        self.policy = self.policy.to(self.device)
        with th.no_grad():  # the initial policy: a = 0
            for p in self.policy.parameters():
                p.zero_()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "buffer"]

    def set_random_seed(self, seed: int | None = None) -> None:
        super().set_random_seed(seed)
        if seed is not None:
            self.exploration_rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ the policy as numbers
    def _gain(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W, b)`` of the current policy ``a = W x + b`` (raw observation, before clipping)."""
        lin = self.policy.action_net[0]
        return (lin.weight.detach().cpu().numpy().astype(np.float64),
                lin.bias.detach().cpu().numpy().astype(np.float64))

    def _act(self, X: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.clip(X @ W.T + b, self.action_space.low, self.action_space.high)

    def _behaviour(self) -> Any:
        """``x (n, d) -> π(x) (n, m)``, the current policy (clipped) the data are collected around."""
        W, b = self._gain()
        return lambda x: self._act(x, W, b)

    def _costs(self, rewards: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        """What the buffer keeps as the stage cost of a step: ``c = −r`` (n,)."""
        return -np.asarray(rewards, dtype=np.float64)

    # ------------------------------------------------------------------ learning
    def _collect(self, callback: BaseCallback) -> None:
        """``n_steps`` exploring steps of every sub-environment into the buffer."""
        env = self.env
        act = self._behaviour()
        n, m = env.num_envs, self.action_space.shape[0]
        X, A, C, Xn, T = [], [], [], [], []
        callback.on_rollout_start()
        obs = self._last_obs
        for _ in range(self.n_steps):
            x = np.asarray(obs, dtype=np.float64).reshape(n, -1)
            a = act(x) + self.exploration_std * self.exploration_rng.standard_normal((n, m))
            a = np.clip(a, self.action_space.low, self.action_space.high)
            obs, rewards, dones, infos = env.step(a.astype(np.float32))
            nxt = np.asarray(obs, dtype=np.float64).reshape(n, -1).copy()
            term = np.zeros(n, dtype=bool)
            for i in np.flatnonzero(dones):
                nxt[i] = infos[i]["terminal_observation"]
                term[i] = not infos[i].get("TimeLimit.truncated", False)
            X.append(x)
            A.append(a)
            C.append(self._costs(rewards, infos))
            Xn.append(nxt)
            T.append(term)
            self.num_timesteps += n
            self._update_info_buffer(infos, dones)
            callback.update_locals(locals())
            callback.on_step()
        self._last_obs = obs
        callback.on_rollout_end()
        batch = tuple(np.concatenate(v) for v in (X, A, C, Xn, T))
        if self.obs_scale is None:  # fixed once: the data of every iteration in the same units
            std = batch[0].std(axis=0)
            self.obs_scale = np.where(std > 0, std, 1.0)
        if self.buffer is not None:
            batch = tuple(np.concatenate([old, new]) for old, new in zip(self.buffer, batch))
        self.buffer = tuple(v[-self.buffer_size:] for v in batch)

    def _lstdq(self, W: np.ndarray, b: np.ndarray, chunk: int = 20_000) -> np.ndarray:
        """``H`` of ``Q^π`` for ``π(x) = clip(W x + b)`` from the buffer (step 2 of the docstring)."""
        s = self.obs_scale
        dim = len(s) + self.action_space.shape[0] + 1
        p = dim * (dim + 1) // 2
        M = np.zeros((p, p))
        v = np.zeros(p)
        for start in range(0, len(self.buffer[2]), chunk):
            X, A, C, Xn, T = (arr[start:start + chunk] for arr in self.buffer)
            one = np.ones((len(C), 1))
            phi = quadratic_features(np.hstack([X / s, A, one]))
            phin = quadratic_features(np.hstack([Xn / s, self._act(Xn, W, b), one])) * (~T)[:, None]
            M += phi.T @ (phi - self.gamma * phin)
            v += phi.T @ C
        lam = self.ridge * np.trace(M) / p
        # least squares, minimum norm: monomials that never vary (an observation entry that is
        # always 0, e.g. the reference of task="regulate") get a zero coefficient
        theta = np.linalg.lstsq(M + lam * np.eye(p), v, rcond=None)[0]
        return symmetric_matrix(theta, dim)

    def _improve(self) -> bool:
        """One evaluation + improvement; False (policy kept) if ``H_aa`` is not positive definite."""
        W, b = self._gain()
        H = self._lstdq(W, b)
        d, m = len(self.obs_scale), self.action_space.shape[0]
        Haa = H[d:d + m, d:d + m]
        try:
            np.linalg.cholesky(Haa)
        except np.linalg.LinAlgError:
            return False
        W_new = -np.linalg.solve(Haa, H[d:d + m, :d]) / self.obs_scale
        b_new = -np.linalg.solve(Haa, H[d:d + m, d + m])
        lin = self.policy.action_net[0]
        with th.no_grad():
            lin.weight.copy_(th.as_tensor(W_new, dtype=lin.weight.dtype))
            lin.bias.copy_(th.as_tensor(b_new, dtype=lin.bias.dtype))
        return True

    def learn(self, total_timesteps: int, callback: Any = None, log_interval: int = 1,
              tb_log_name: str = "LSPI", reset_num_timesteps: bool = True, progress_bar: bool = False) -> LSPI:
        total_timesteps, callback = self._setup_learn(total_timesteps, callback, reset_num_timesteps,
                                                      tb_log_name, progress_bar)
        callback.on_training_start(locals(), globals())
        while self.num_timesteps < total_timesteps:
            self._collect(callback)
            convex = self._improve()
            self._n_updates += 1
            self.logger.record("train/iterations", self._n_updates)
            self.logger.record("train/convex", int(convex))
            self.logger.record("train/transitions", len(self.buffer[2]))
            if log_interval and self._n_updates % log_interval == 0:
                self.logger.dump(step=self.num_timesteps)
        callback.on_training_end()
        return self
