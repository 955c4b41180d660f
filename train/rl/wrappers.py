"""Vectorised-env wrappers used in training."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["ScaledReward"]


class ScaledReward(VecEnvWrapper):
    """Training rewards ``clip(scale · r, −clip, clip)`` (``clip`` None: no clipping).

    Placed above ``VecMonitor``, so the monitor still records the raw returns.
    """

    def __init__(self, venv: VecEnv, scale: float = 1.0, clip: float | None = None) -> None:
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
