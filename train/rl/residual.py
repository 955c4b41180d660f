"""Residual reinforcement learning on top of a model-based controller (Silver et al. 2018,
"Residual policy learning"; Johannink et al. 2019): the agent learns only what the model misses.

The env's (normalised) action is ``a = clip(a_base + scale · a_residual, −1, 1)``: ``a_base`` the
base controller's action for the current observation, ``a_residual ∈ [−1, 1]`` the agent's. The
agent observes ``[obs, a_base]``; with a zero residual the episode is the base controller's, bit
for bit. Base controllers (the ``base`` hyperparameter): ``"causal"``, the causal LQT
(:class:`controllers.LQTPolicy` method ``causal``: it sees the same reference window as the agent,
so a residual over it cannot cheat by knowing the future), ``"classical"``, the same causal LQT
designed with ``Q1 = 0`` (degradation-blind: the tracker a designer who ignores the winding
would use, with the same window) and ``"mpc"`` (:class:`controllers.MPCController`, which reads
the episode's reference ``H`` steps ahead). Hyperparameters:
``base`` (default ``"causal"``), ``residual_scale`` (default 0.2: the residual can move the
action by 20 % of its range), ``base_preview_steps`` (causal bases only; default: the env's
``preview_steps``): the window the base controller is designed for and reads, the first
``base_preview_steps + 1`` samples of the agent's (a residual that sees more of the reference than its
base, e.g. a 60-step window over the 20-step causal LQT, has something to add even where the base is
the best affine policy of its own window), ``zero_init`` (default true: the actor's output layer starts at
zero, so that the untrained agent's deterministic action is the base controller's, as in Silver
et al.'s residual policy learning; exploration noise is unchanged) and ``critic_burn_in``
(default 0: timesteps during which only the critic and the entropy coefficient learn and the
actor stays the zero residual — Silver et al.'s burn-in, which keeps an untrained critic's
gradient from pulling a near-optimal base controller away before the critic can rank actions) and
``actor_learning_rate`` (default: SAC's ``learning_rate``; Adam moves every actor weight by about
the learning rate per update whatever the size of the critic's gradient, so a residual over a
near-optimal base needs a smaller one than the critic).

:class:`ResidualSAC` is the algorithm (SB3's SAC with the burn-in).

:class:`BaseController` computes ``a_base`` for rows of observations (training: the SB3 env's
raw observations; evaluation: the rollout engine's), :class:`ResidualAction` is the training
wrapper (a ``VecEnvWrapper`` directly over the raw env, below ``VecMonitor``/``VecNormalize``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ema_env.config import EnvConfig
from ema_env.validate import boolean, integer, positive_real

__all__ = ["BASES", "DEFAULT_SCALE", "BaseController", "ResidualAction", "ResidualSAC", "ResidualSettings", "base_window", "residual_settings",
           "zero_init_setting", "zero_residual", "zero_residual_output"]

BASES = ("causal", "classical", "mpc")
DEFAULT_SCALE = 0.2


class ResidualSettings(NamedTuple):
    """A residual agent's base controller, residual scale and the base's preview window
    (``None``: the env's ``preview_steps``)."""

    base: str
    scale: float
    base_preview_steps: int | None = None


def residual_settings(hyperparams: dict[str, Any]) -> ResidualSettings:
    """:class:`ResidualSettings` from the hyperparameters ``base``, ``residual_scale`` and
    ``base_preview_steps`` (defaults ``"causal"``, 0.2, None).

    Raises:
        ValueError: ``base`` not one of :data:`BASES`, ``residual_scale`` not in (0, 2],
            ``base_preview_steps`` not an integer ≥ 0 or given with the ``"mpc"`` base (the MPC's
            look-ahead is its ``horizon``).
    """
    base = hyperparams.get("base", "causal")
    scale = hyperparams.get("residual_scale", DEFAULT_SCALE)
    if base not in BASES:
        raise ValueError(f"base must be one of {BASES}, got {base!r}")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale <= 2:
        raise ValueError(f"residual_scale must be a number in (0, 2], got {scale!r}")
    return ResidualSettings(base, float(scale), _base_preview(base, hyperparams.get("base_preview_steps")))


def _base_preview(base: str, preview: Any) -> int | None:
    """``base_preview_steps`` checked on its own: None, or an integer ≥ 0 with a causal base."""
    if preview is None:
        return None
    preview = integer("base_preview_steps", preview, minimum=0)
    if base == "mpc":
        raise ValueError("base_preview_steps applies to the causal bases ('causal', 'classical'); "
                         "the MPC reads the reference its horizon ahead")
    return preview


def base_window(base: str, base_preview_steps: int | None, preview_steps: int) -> int:
    """The base controller's window ``H_b``: ``base_preview_steps``, or the env's ``preview_steps``
    when None.

    Raises:
        ValueError: ``base_preview_steps`` not an integer ≥ 0, given with the ``"mpc"`` base, or
            above the env's ``preview_steps`` (the base reads the agent's window).
    """
    preview = _base_preview(base, base_preview_steps)
    if preview is None:
        return preview_steps
    if preview > preview_steps:
        raise ValueError(f"base_preview_steps ({preview}) must be <= env_kwargs preview_steps ({preview_steps}): "
                         "the base reads the agent's window")
    return preview


def zero_init_setting(hyperparams: dict[str, Any]) -> bool:
    """``zero_init`` from the hyperparameters (default True)."""
    return boolean("zero_init", hyperparams.get("zero_init", True))


def zero_residual_output(model: Any) -> None:
    """Set the weights and bias of the SAC actor's mean layer (``actor.mu``) to zero: its
    deterministic action is then ``tanh(0) = 0``, the zero residual, for every observation."""
    import torch

    with torch.no_grad():
        model.actor.mu.weight.zero_()
        model.actor.mu.bias.zero_()


def zero_residual(model: Any) -> None:
    """Make a residual agent's deterministic residual exactly zero, so that it acts as its base
    controller: SAC's mean layer (:func:`zero_residual_output`); a linear policy (``residual_ars``,
    ``residual_lspi``: sb3-contrib's ``LinearPolicy``, no squashing or ``tanh(0) = 0``) every
    parameter.

    Raises:
        TypeError: a model whose residual this does not know how to zero.
    """
    import torch
    from sb3_contrib.ars.policies import ARSPolicy

    if isinstance(model, SAC):
        zero_residual_output(model)
    elif isinstance(model.policy, ARSPolicy):
        with torch.no_grad():
            for p in model.policy.parameters():
                p.zero_()
    else:
        raise TypeError(f"cannot zero the residual of a {type(model).__name__}")


class ResidualSAC(SAC):
    """SAC (Haarnoja et al. 2018, SB3's :class:`~stable_baselines3.SAC`) with a critic burn-in and
    its own actor learning rate: while ``num_timesteps < critic_burn_in`` the actor's learning rate
    is 0 (its Adam step is then exactly zero), so the critic and the entropy coefficient learn on
    the base controller's (noisy) episodes and the deterministic action stays what it was (the base
    controller's, with ``zero_init``); afterwards it is ``actor_learning_rate`` (a constant; None:
    the schedule of ``learning_rate``, as SAC). ``critic_burn_in = 0`` and
    ``actor_learning_rate = None`` is SB3's SAC. All other arguments are SAC's.

    Raises:
        ValueError: ``critic_burn_in`` not an integer ≥ 0, ``actor_learning_rate`` not a number > 0.
    """

    def __init__(self, *args: Any, critic_burn_in: int = 0, actor_learning_rate: float | None = None,
                 **kwargs: Any) -> None:
        self.critic_burn_in = integer("critic_burn_in", critic_burn_in, minimum=0)
        self.actor_learning_rate = (None if actor_learning_rate is None
                                    else positive_real("actor_learning_rate", actor_learning_rate))
        super().__init__(*args, **kwargs)

    def _update_learning_rate(self, optimizers: Any) -> None:
        super()._update_learning_rate(optimizers)
        if self.num_timesteps < self.critic_burn_in:
            lr = 0.0
        elif self.actor_learning_rate is not None:
            lr = self.actor_learning_rate
        else:
            return
        for group in self.actor.optimizer.param_groups:
            group["lr"] = lr


class BaseController:
    """The base controller's normalised action for rows of ``[z, r_k … r_{k+H}]`` observations of
    ``config`` (full state; raw, not normalised). ``preview_steps``: the causal bases' window
    ``H_b ≤ H`` (default ``H``); they are designed for it and read ``r_k … r_{k+H_b}``.

    Raises:
        ValueError: an observation without the state, ``preview_steps`` above the env's or
            given with the MPC base.
    """

    def __init__(self, config: EnvConfig, base: str, rows: int, preview_steps: int | None = None) -> None:
        if config.observation != "state":
            raise ValueError("a residual agent needs the state in its observation (observation='state')")
        self.config = config
        self.base = base
        self.rows = rows
        self._k = np.zeros(rows, dtype=np.int64)
        self.preview_steps = base_window(base, preview_steps, config.preview_steps)
        if base in ("causal", "classical"):
            from controllers import FeedbackLaw, LQTPolicy

            design = replace(config, preview_steps=self.preview_steps)
            if base == "classical":  # the same task with Q1 = 0
                design = replace(design, weights=replace(config.weights, Q1=np.zeros((1, 1))))
            gains = LQTPolicy(design, method="causal").causal_gains
            # the law reads the first H_b + 1 samples of the window (K_w zero-padded to H + 1)
            self._law = FeedbackLaw.from_designs([gains] * rows, N=1, window=config.preview_steps + 1)
            self._mpc = None
        else:
            from controllers import MPCController

            self._law = None
            self._mpc = MPCController(config, thermal_model=config.model.thermal_model)

    def start(self, rows: np.ndarray, references: list[np.ndarray] | None = None) -> None:
        """Episodes start in ``rows`` (the MPC needs their references)."""
        self._k[rows] = 0
        if self._mpc is not None:
            if references is None:
                raise ValueError("the MPC base needs the episodes' references")
            for i, r in zip(rows, references):
                self._mpc.reset_row(int(i), r)
                self._mpc.prepare(int(i))

    def act(self, obs64: np.ndarray, advance: bool = True) -> np.ndarray:
        """``a_base`` (rows,) in ``[−1, 1]`` for the rows' observations (each at its own step)."""
        if self._law is not None:
            u = self._law.control(0, obs64)
        else:
            u = np.array([self._mpc.control_row(i, int(min(self._k[i], self.config.episode_steps - 1)), obs64[i, :6])
                          for i in range(self.rows)])
        if advance:
            self._k += 1
        return np.clip(u / self.config.action_limit, -1.0, 1.0)


class ResidualAction(VecEnvWrapper):
    """Training wrapper (module docstring) over the raw SB3 ``VecEnv`` of ``EMADegradation-v0``:
    observations ``[obs, a_base]``, actions residuals. ``infos`` carry ``base_action`` and
    ``residual``; a finished episode's ``terminal_observation`` is augmented with the base action
    of that observation (the causal bases are stateless; the MPC's is its last action)."""

    def __init__(self, venv: VecEnv, config: EnvConfig, base: str = "causal", scale: float = DEFAULT_SCALE,
                 base_preview_steps: int | None = None) -> None:
        low = np.append(venv.observation_space.low, -1.0).astype(np.float32)
        high = np.append(venv.observation_space.high, 1.0).astype(np.float32)
        super().__init__(venv, observation_space=spaces.Box(low, high, dtype=np.float32))
        self.scale = float(scale)
        self.controller = BaseController(config, base, venv.num_envs, base_preview_steps)
        self._a_base = np.zeros(venv.num_envs)
        self._residual = np.zeros(venv.num_envs)

    def _references(self, rows: np.ndarray) -> list[np.ndarray] | None:
        if self.controller.base != "mpc":
            return None
        return [np.asarray(self.venv.get_attr("reference_trajectory", indices=[int(i)])[0]).reshape(-1) for i in rows]

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        self._a_base = self.controller.act(np.asarray(obs, dtype=np.float64))
        return np.concatenate([obs, self._a_base[:, None].astype(obs.dtype)], axis=1)

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        rows = np.arange(self.num_envs)
        self.controller.start(rows, self._references(rows))
        return self._augment(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._residual = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)
        a = np.clip(self._a_base + self.scale * self._residual, -1.0, 1.0)
        self.venv.step_async(a[:, None].astype(np.float32))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info["base_action"] = float(self._a_base[i])
            info["residual"] = float(self._residual[i])
            if "terminal_observation" in info:
                t_obs = np.asarray(info["terminal_observation"], dtype=np.float64)[None]
                a_t = (self.controller.act(np.repeat(t_obs, self.num_envs, axis=0), advance=False)[i]
                       if self.controller.base != "mpc" else self._a_base[i])
                info["terminal_observation"] = np.append(info["terminal_observation"], np.float32(a_t))
        ended = np.flatnonzero(dones)
        if ended.size:
            self.controller.start(ended, self._references(ended))
        return self._augment(obs), rewards, dones, infos
