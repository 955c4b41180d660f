"""Residual reinforcement learning on top of a model-based controller (Silver et al. 2018,
"Residual policy learning"; Johannink et al. 2019): the agent learns only what the model misses.

The env's (normalised) action is ``a = clip(a_base + scale · a_residual, −1, 1)``: ``a_base`` the
base controller's action for the current observation, ``a_residual ∈ [−1, 1]`` the agent's. The
agent observes ``[obs, a_base]``; with a zero residual the episode is the base controller's, bit
for bit. Base controllers (the ``base`` hyperparameter): ``"causal"``, the causal LQT
(:class:`controllers.LQTPolicy` method ``causal``: it sees the same reference window as the agent,
so a residual over it cannot cheat by knowing the future), and ``"classical"``, the same causal LQT
designed with ``Q1 = 0`` (degradation-blind: the tracker a designer who ignores the winding
would use, with the same window). Hyperparameters:
``base`` (default ``"causal"``), ``residual_scale`` (default 0.2: the residual can move the
action by 20 % of its range) and ``base_preview_steps`` (default: the env's
``preview_steps``): the window the base controller is designed for and reads, the first
``base_preview_steps + 1`` samples of the agent's (a residual that sees more of the reference than its
base, e.g. a 60-step window over the 20-step causal LQT, has something to add even where the base is
the best affine policy of its own window).

:class:`BaseController` computes ``a_base`` for rows of observations (training: the SB3 env's
raw observations; evaluation: the rollout engine's), :class:`ResidualAction` is the training
wrapper (a ``VecEnvWrapper`` directly over the raw env, below ``VecMonitor``/``VecNormalize``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ema_env.config import EnvConfig
from ema_env.validate import integer

__all__ = ["BASES", "DEFAULT_SCALE", "BaseController", "ResidualAction", "ResidualSettings", "base_window",
           "residual_action", "zero_residual"]

BASES = ("causal", "classical")
DEFAULT_SCALE = 0.2


class ResidualSettings(NamedTuple):
    """A residual agent's base controller, residual scale and the base's preview window
    (``None``: the env's ``preview_steps``); :meth:`from_hyperparams` reads them."""

    base: str
    scale: float
    base_preview_steps: int | None = None

    @classmethod
    def from_hyperparams(cls, hyperparams: dict[str, Any], env_preview_steps: int | None = None,
                         ) -> ResidualSettings:
        """The settings of the hyperparameters ``base``, ``residual_scale`` and ``base_preview_steps``
        (defaults ``"causal"``, 0.2, None), validated; with ``env_preview_steps`` (the agent's env's
        ``preview_steps``) the base's window is checked to lie within it (:func:`base_window`).

        Raises:
            ValueError: naming the key: ``base`` not one of :data:`BASES`, ``residual_scale`` not in
                (0, 2], ``base_preview_steps`` not an integer ≥ 0 or above ``env_preview_steps``.
        """
        base = hyperparams.get("base", "causal")
        scale = hyperparams.get("residual_scale", DEFAULT_SCALE)
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, got {base!r}")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale <= 2:
            raise ValueError(f"residual_scale must be a number in (0, 2], got {scale!r}")
        settings = cls(base, float(scale), _base_preview(hyperparams.get("base_preview_steps")))
        if env_preview_steps is not None:
            base_window(settings.base_preview_steps, env_preview_steps)
        return settings


def _base_preview(preview: Any) -> int | None:
    """``base_preview_steps`` checked on its own: None, or an integer ≥ 0."""
    return None if preview is None else integer("base_preview_steps", preview, minimum=0)


def base_window(base_preview_steps: int | None, preview_steps: int) -> int:
    """The base controller's window ``H_b``: ``base_preview_steps``, or the env's ``preview_steps``
    when None.

    Raises:
        ValueError: ``base_preview_steps`` not an integer ≥ 0, or above the env's ``preview_steps``
            (the base reads the agent's window).
    """
    preview = _base_preview(base_preview_steps)
    if preview is None:
        return preview_steps
    if preview > preview_steps:
        raise ValueError(f"base_preview_steps ({preview}) must be <= env_kwargs preview_steps ({preview_steps}): "
                         "the base reads the agent's window")
    return preview


def residual_action(a_base: np.ndarray, scale: float, residual: np.ndarray) -> np.ndarray:
    """The env's normalised action ``clip(a_base + scale · residual, −1, 1)`` (module docstring)."""
    return np.clip(a_base + scale * residual, -1.0, 1.0)


def zero_residual(model: Any) -> None:
    """Make a residual agent's deterministic residual exactly zero, so that it acts as its base
    controller: every parameter of its linear policy (``residual_lspi``: sb3-contrib's
    ``LinearPolicy``, no squashing).

    Raises:
        TypeError: a model whose residual this does not know how to zero.
    """
    import torch
    from sb3_contrib.ars.policies import ARSPolicy

    if not isinstance(getattr(model, "policy", None), ARSPolicy):
        raise TypeError(f"cannot zero the residual of a {type(model).__name__}")
    with torch.no_grad():
        for p in model.policy.parameters():
            p.zero_()


class BaseController:
    """The base controller's normalised action for rows of ``[z, r_k … r_{k+H}]`` observations of
    ``config`` (full state; raw, not normalised). ``preview_steps``: the base's window
    ``H_b ≤ H`` (default ``H``); it is designed for it and reads ``r_k … r_{k+H_b}``.

    Raises:
        ValueError: an observation without the state, or ``preview_steps`` above the env's.
    """

    def __init__(self, config: EnvConfig, base: str, rows: int, preview_steps: int | None = None) -> None:
        from controllers import FeedbackLaw, LQTPolicy

        if config.observation != "state":
            raise ValueError("a residual agent needs the state in its observation (observation='state')")
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, got {base!r}")
        self.config = config
        self.base = base
        self.rows = rows
        self.preview_steps = base_window(preview_steps, config.preview_steps)
        design = replace(config, preview_steps=self.preview_steps)
        if base == "classical":  # the same task with Q1 = 0
            design = replace(design, weights=replace(config.weights, Q1=np.zeros((1, 1))))
        gains = LQTPolicy(design, method="causal").causal_gains
        # the law reads the first H_b + 1 samples of the window (K_w zero-padded to H + 1)
        self._law = FeedbackLaw.from_designs([gains] * rows, N=1, window=config.preview_steps + 1)

    def act(self, obs64: np.ndarray) -> np.ndarray:
        """``a_base`` (rows,) in ``[−1, 1]`` for the rows' observations (the base is stateless)."""
        return np.clip(self._law.control(0, obs64) / self.config.action_limit, -1.0, 1.0)


class ResidualAction(VecEnvWrapper):
    """Training wrapper (module docstring) over the raw SB3 ``VecEnv`` of ``EMADegradation-v0``:
    observations ``[obs, a_base]``, actions residuals. ``infos`` carry ``base_action`` and
    ``residual``; a finished episode's ``terminal_observation`` is augmented with the base action
    of that observation."""

    def __init__(self, venv: VecEnv, config: EnvConfig, base: str = "causal", scale: float = DEFAULT_SCALE,
                 base_preview_steps: int | None = None) -> None:
        low = np.append(venv.observation_space.low, -1.0).astype(np.float32)
        high = np.append(venv.observation_space.high, 1.0).astype(np.float32)
        super().__init__(venv, observation_space=spaces.Box(low, high, dtype=np.float32))
        self.scale = float(scale)
        self.controller = BaseController(config, base, venv.num_envs, base_preview_steps)
        self._a_base = np.zeros(venv.num_envs)
        self._residual = np.zeros(venv.num_envs)

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        self._a_base = self.controller.act(np.asarray(obs, dtype=np.float64))
        return np.concatenate([obs, self._a_base[:, None].astype(obs.dtype)], axis=1)

    def reset(self) -> VecEnvObs:
        return self._augment(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        self._residual = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)
        a = residual_action(self._a_base, self.scale, self._residual)
        self.venv.step_async(a[:, None].astype(np.float32))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info["base_action"] = float(self._a_base[i])
            info["residual"] = float(self._residual[i])
            if "terminal_observation" in info:
                t_obs = np.asarray(info["terminal_observation"], dtype=np.float64)[None]
                a_t = self.controller.act(np.repeat(t_obs, self.num_envs, axis=0))[i]
                info["terminal_observation"] = np.append(info["terminal_observation"], np.float32(a_t))
        return self._augment(obs), rewards, dones, infos
