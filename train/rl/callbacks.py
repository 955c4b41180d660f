"""Stable-Baselines3 callbacks of a training run."""

from __future__ import annotations

from collections.abc import Callable

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["BoundaryCallback"]


class BoundaryCallback(BaseCallback):
    """Calls ``on_boundary()`` at the start of every rollout: where model, normalisation statistics
    and (SAC/TD3) replay buffer are consistent, so evaluations and checkpoints taken there can be
    resumed exactly (for SAC/TD3 a rollout is ``train_freq`` steps; for PPO ``n_steps``)."""

    def __init__(self, on_boundary: Callable[[], None], verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        self.on_boundary = on_boundary

    def _on_rollout_start(self) -> None:
        self.on_boundary()

    def _on_step(self) -> bool:
        return True
