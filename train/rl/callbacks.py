"""Stable-Baselines3 callbacks of a training run."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["BoundaryCallback", "CommonEpisodesCallback"]

#: Seeds of common-episode training: ``COMMON_SEED_BASE · (run seed + 1) + timesteps`` at the start
#: of an iteration (never a validation ``20000…``, held-out ``10000…`` or scale ``30000…`` seed).
COMMON_SEED_BASE = 1_000_000_000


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


class CommonEpisodesCallback(BaseCallback):
    """At every rollout start (for ARS: every iteration) gives the
    :class:`~train.rl.wrappers.CommonEpisodes` wrapper the iteration's seed,
    ``COMMON_SEED_BASE · (seed + 1) + num_timesteps``: new episodes every iteration, the same for
    all its candidates, and the same again when a killed run resumes at that iteration."""

    def __init__(self, wrapper: Any, seed: int, verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        self.wrapper = wrapper
        self.seed = int(seed)

    def _on_rollout_start(self) -> None:
        self.wrapper.use_seed(COMMON_SEED_BASE * (self.seed + 1) + int(self.model.num_timesteps))

    def _on_step(self) -> bool:
        return True
