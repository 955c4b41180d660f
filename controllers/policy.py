"""``LQTPolicy``: the analytic controllers as Stable-Baselines3-style policies.

``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)`` has SB3's
signature, so ``stable_baselines3.common.evaluation.evaluate_policy(LQTPolicy(env), env)`` runs it
like a trained agent. At each episode start it reads the model, the weights and the episode's
reference from the environment it was given (a ``gym.Env``, the native vector env or any SB3
``VecEnv`` over ``EMADegradation-v0``), designs the controller, and from then on acts on the
observation alone: ``u_k = −K_k z_k + f_k`` with ``z_k = obs[:6]`` (the causal LQT uses the
observed reference window instead of ``f_k``). It returns the normalised action ``u / action_limit``
clipped to ``[-1, 1]``; ``clip_fraction`` says how often it had to clip.

Methods (``task="regulate"`` gives the corresponding LQR):

==============  ==============================================================================
``exact``       the true optimum on the simulated model (:mod:`controllers.exact`)
``paper``       the paper's recursions as printed (:mod:`controllers.paper`)
``causal``      infinite-horizon tracker with a reference generator (:mod:`controllers.causal`)
``classical``   the LQT of the plant alone (Q1 = 0, no d): degradation-blind baseline
==============  ==============================================================================

``horizon="finite"`` (default; time-varying gains over the episode) or ``"infinite"``
(steady-state gains); ``causal`` is infinite-horizon only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ema_env.config import EnvConfig

from .causal import DEFAULT_GAMMA, causal_gain
from .exact import (
    LQDesign,
    classical_design,
    lq_design,
    riccati_gains,
    steady_state_lq_design,
)
from .paper import paper_design, paper_steady_state_design
from .problem import augmented_lq

__all__ = ["LQTPolicy", "METHODS", "HORIZONS"]

METHODS = ("exact", "paper", "causal", "classical")
HORIZONS = ("finite", "infinite")


class _EnvAccess:
    """Reads the configuration and the per-episode reference of the env(s) behind ``env``."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.kind, self.config = self._probe(env)
        self.vecnormalize = self._find_vecnormalize(env)

    @staticmethod
    def _probe(env: Any) -> tuple[str, EnvConfig]:
        if hasattr(env, "get_attr") and hasattr(env, "num_envs") and hasattr(env, "step_async"):
            try:
                cfg = env.get_attr("config", indices=[0])[0]
            except AttributeError:
                cfg = None
            if isinstance(cfg, EnvConfig):
                return "sb3", cfg
        unwrapped = getattr(env, "unwrapped", env)
        cfg = getattr(unwrapped, "config", None)
        if isinstance(cfg, EnvConfig):
            if hasattr(unwrapped, "reference_trajectories"):
                return "gym_vector", cfg
            return "gym", cfg
        raise ValueError(
            "env must be EMADegradation-v0 (a gymnasium env, its native vector env, or a "
            f"Stable-Baselines3 VecEnv over it), got {type(env).__name__}"
        )

    @staticmethod
    def _find_vecnormalize(env: Any):
        try:
            from stable_baselines3.common.vec_env import VecNormalize
        except ImportError:  # pragma: no cover
            return None
        e = env
        while e is not None:
            if isinstance(e, VecNormalize):
                return e if e.norm_obs else None
            e = getattr(e, "venv", None)
        return None

    @property
    def num_envs(self) -> int:
        return int(getattr(self.env, "num_envs", 1))

    def reference(self, i: int) -> np.ndarray:
        if self.kind == "sb3":
            ref = self.env.get_attr("reference_trajectory", indices=[i])[0]
        elif self.kind == "gym_vector":
            ref = self.env.unwrapped.reference_trajectories[i]
        else:
            ref = self.env.unwrapped.reference_trajectory
        if ref is None:
            raise RuntimeError("the environment has no reference yet: reset it before predict()")
        return np.asarray(ref, dtype=np.float64).reshape(-1)

    def raw_obs(self, obs: np.ndarray) -> np.ndarray:
        if self.vecnormalize is not None:
            return self.vecnormalize.unnormalize_obs(obs)
        return obs


class LQTPolicy:
    """An analytic LQT/LQR as an SB3-style policy on ``EMADegradation-v0`` (module docstring).

    Args:
        env: the environment the policy will act on (it is read at each episode start).
        method: ``"exact"`` | ``"paper"`` | ``"causal"`` | ``"classical"``.
        horizon: ``"finite"`` | ``"infinite"`` (``"causal"``: infinite only).
        gamma: discount of the causal LQT (default :data:`controllers.causal.DEFAULT_GAMMA`).
        F: reference generator of the causal LQT acting on the observed window
            ``[r_k … r_{k+H}]`` ((H+1) × (H+1); default: shift and hold the last sample).

    Raises:
        ValueError: unknown ``method``/``horizon``, a combination that does not exist, or an
            ``env`` that is not ``EMADegradation-v0``.
    """

    def __init__(
        self, env: Any, method: str = "exact", horizon: str | None = None, gamma: float | None = None,
        F: Any = None,
    ):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if horizon is None:
            horizon = "infinite" if method == "causal" else "finite"
        if horizon not in HORIZONS:
            raise ValueError(f"horizon must be one of {HORIZONS}, got {horizon!r}")
        if method == "causal" and horizon != "infinite":
            raise ValueError("method='causal' is an infinite-horizon controller: use horizon='infinite'")
        if (gamma is not None or F is not None) and method != "causal":
            raise ValueError("gamma and F apply to method='causal' only")
        self.method = method
        self.horizon = horizon
        self.gamma = DEFAULT_GAMMA if gamma is None else float(gamma)
        self._access = _EnvAccess(env)
        cfg = self._access.config
        self.config = cfg
        self.model = cfg.model
        self.weights = cfg.weights
        self.action_limit = cfg.action_limit
        self.observation_space = cfg.observation_space()
        self.action_space = cfg.action_space()
        self._obs_dim = cfg.obs_dim
        self._lq = augmented_lq(self.model, self.weights)
        self._gains_cache: dict[int, tuple] = {}
        self._designs: list[LQDesign | None] = []
        self._k = np.zeros(0, dtype=np.int64)
        self._causal: tuple[np.ndarray, np.ndarray] | None = None
        if method == "causal":
            W = cfg.preview_steps + 1
            if F is not None:
                F = np.asarray(F, dtype=np.float64)
                if F.shape != (W, W):
                    raise ValueError(
                        f"F must be {W}x{W} (the observed reference window r_k … r_(k+H), H = "
                        f"preview_steps = {cfg.preview_steps}), got shape {F.shape}"
                    )
            self._causal = causal_gain(self.model, self.weights, F=F, gamma=self.gamma, window=W)
        self.n_predictions = 0
        self.n_clipped = 0

    # ------------------------------------------------------------------ design
    def design(self, reference: np.ndarray) -> LQDesign:
        """The controller for one episode with references ``r_0 … r_N`` (not used by ``causal``)."""
        r = np.asarray(reference, dtype=np.float64).reshape(-1)
        if self.weights.task == "regulate":
            r = np.zeros_like(r)
        if self.method == "exact":
            if self.horizon == "infinite":
                return steady_state_lq_design(self._lq, r, meta={"method": "exact", "horizon": "infinite"})
            N = r.size - 1
            if N not in self._gains_cache:
                self._gains_cache = {N: riccati_gains(self._lq, N)}
            return lq_design(self._lq, r, gains=self._gains_cache[N], meta={"method": "exact", "horizon": "finite"})
        if self.method == "paper":
            if self.horizon == "infinite":
                return paper_steady_state_design(self.model, self.weights, r)
            return paper_design(self.model, self.weights, r)
        if self.method == "classical":
            return classical_design(self.model, self.weights, r, horizon=self.horizon)
        raise ValueError("the causal LQT has no per-episode design")  # pragma: no cover

    # ------------------------------------------------------------------ SB3 API
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Normalised action(s) for observation(s) of shape (obs_dim,) or (n_envs, obs_dim).

        ``episode_start`` (n_envs,) marks sub-environments whose episode starts with this
        observation (SB3 passes the previous step's dones); the first call counts as a start.
        The analytic policies are deterministic; ``deterministic`` is accepted and ignored.
        """
        obs = np.asarray(observation)
        batched = obs.ndim == 2
        if obs.shape[-1] != self._obs_dim or obs.ndim not in (1, 2):
            raise ValueError(
                f"observation must have shape ({self._obs_dim},) or (n_envs, {self._obs_dim}), got {obs.shape}"
            )
        obs2 = self._access.raw_obs(obs.reshape(-1, self._obs_dim)).astype(np.float64)
        n = obs2.shape[0]
        if len(self._designs) != n:
            self._designs = [None] * n
            self._k = np.zeros(n, dtype=np.int64)
            starts = np.ones(n, dtype=bool)
        elif episode_start is None:
            starts = np.zeros(n, dtype=bool)
        else:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape != (n,):
                raise ValueError(f"episode_start must have shape ({n},), got {np.shape(episode_start)}")
        for i in np.flatnonzero(starts):
            self._k[i] = 0
            if self._causal is None:
                self._designs[i] = self.design(self._access.reference(int(i)))
        z = obs2[:, :6]
        if self._causal is not None:
            Kz, Kw = self._causal
            u = -(z @ Kz.T)[:, 0]
            if Kw.shape[1]:
                u -= (obs2[:, 6 : 6 + Kw.shape[1]] @ Kw.T)[:, 0]
        else:
            u = np.empty(n)
            for i in range(n):
                d = self._designs[i]
                k = int(self._k[i])
                if k >= d.N:
                    raise RuntimeError(
                        f"sub-environment {i} is at step {k} but its design covers N = {d.N} steps; "
                        "pass episode_start at resets"
                    )
                u[i] = d.control(k, z[i])[0]
        self._k += 1
        a = u / self.action_limit
        clipped = np.abs(a) > 1.0
        self.n_predictions += n
        self.n_clipped += int(clipped.sum())
        a = np.clip(a, -1.0, 1.0).astype(np.float32)[:, None]
        return (a if batched else a[0]), None

    @property
    def causal_gains(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(K_z, K_w)`` of the causal LQT (``u = −K_z z − K_w w``), ``None`` for other methods."""
        return self._causal

    @property
    def clip_fraction(self) -> float:
        """Fraction of predicted actions that had to be clipped to [-1, 1]."""
        return self.n_clipped / self.n_predictions if self.n_predictions else 0.0

    def reset_stats(self) -> None:
        self.n_predictions = 0
        self.n_clipped = 0

    def __repr__(self) -> str:
        return f"LQTPolicy(method={self.method!r}, horizon={self.horizon!r})"
