"""The reinforcement-learning algorithms ``ema-degradation train`` offers, by name (the one map
from a name to a Stable-Baselines3 class)."""

from __future__ import annotations

__all__ = ["ALGOS", "OFF_POLICY", "algorithm_class"]

ALGOS = ("ppo", "sac", "td3")
#: Algorithms with a replay buffer (checkpointed with the model).
OFF_POLICY = ("sac", "td3")


def algorithm_class(algo: str) -> type:
    """The Stable-Baselines3 class of ``algo`` (``ValueError`` listing :data:`ALGOS` otherwise)."""
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"ppo": PPO, "sac": SAC, "td3": TD3}
    if algo not in classes:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return classes[algo]
