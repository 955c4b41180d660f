"""Vectorised-env wrappers used in training."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["CommonEpisodes", "ScaledReward"]


class ScaledReward(VecEnvWrapper):
    """Training rewards ``clip(scale · r, −clip, clip)`` (``clip`` None: no clipping).

    Placed above ``VecMonitor`` (``ema-degradation train``) or the zoo's ``Monitor``, so the monitor
    still records the raw returns. rl-baselines3-zoo builds it from a hyperparameters file's
    ``vec_env_wrapper: [train.rl.wrappers.ScaledReward: {scale: s, clip: c}]``.

    Raises:
        ValueError: ``scale`` or ``clip`` not a positive finite number.
    """

    def __init__(self, venv: VecEnv, scale: float = 1.0, clip: float | None = None) -> None:
        for name, value in (("scale", scale), ("clip", clip)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not np.isfinite(value) or value <= 0):
                raise ValueError(f"ScaledReward: {name} must be a positive number, got {value!r}")
        super().__init__(venv)
        self.scale = float(scale)
        self.clip = None if clip is None else float(clip)

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rew, dones, infos = self.venv.step_wait()
        rew = rew * self.scale
        if self.clip is not None:
            rew = np.clip(rew, -self.clip, self.clip)
        return obs, rew, dones, infos


class CommonEpisodes(VecEnvWrapper):
    """Common random numbers for random search: every explicit ``reset()`` reseeds the env with the
    seed last given to :meth:`use_seed` (env ``i`` of the vector: ``seed + i``), so every candidate
    of an ARS iteration (sb3-contrib's ``evaluate_policy`` resets once per candidate) runs the same
    episodes, and ``J(θ + νδ) − J(θ − νδ)`` measures the perturbation rather than the episodes'
    differences. Episodes after an automatic reset follow from the seed too (the env draws
    nothing during an episode). Placed directly over the raw env. The seeds are set by
    :class:`~train.rl.callbacks.CommonEpisodesCallback` at every iteration's start.

    ``shared_rows=True`` (for :class:`~train.rl.batched_ars.BatchedARS`, one candidate per row):
    every row gets ``seed`` itself, so all rows run the same episodes (the raw env must be an
    :class:`ema_env.sb3.EMADegradationSB3VecEnv`, for its ``seed_rows``)."""

    def __init__(self, venv: VecEnv, shared_rows: bool = False) -> None:
        super().__init__(venv)
        self.seed_value: int | None = None
        self.shared_rows = bool(shared_rows)

    def use_seed(self, seed: int) -> None:
        """Episodes of the following explicit resets: those of ``seed``."""
        self.seed_value = int(seed)

    def reset(self) -> VecEnvObs:
        if self.seed_value is not None:
            if self.shared_rows:
                self.venv.seed_rows([self.seed_value] * self.num_envs)
            else:
                self.venv.seed(self.seed_value)
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        return self.venv.step_wait()
