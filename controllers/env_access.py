"""What a policy reads from the environment it acts on, besides the observation: the episode's
reference and the observation normalisation of an SB3 ``VecNormalize`` wrapper.

The configuration itself comes from :func:`ema_env.config.env_config`. Stable-Baselines3 is only
imported when the env is one of its ``VecEnv``s (then it is imported already).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["is_sb3_vec_env", "observation_normalizer", "episode_reference"]


def is_sb3_vec_env(env: Any) -> bool:
    """Whether ``env`` is a Stable-Baselines3 ``VecEnv``."""
    if not type(env).__module__.startswith("stable_baselines3") and not hasattr(env, "step_async"):
        return False
    from stable_baselines3.common.vec_env import VecEnv

    return isinstance(env, VecEnv)


def observation_normalizer(env: Any) -> Any:
    """The ``VecNormalize`` (normalising observations) in an SB3 ``VecEnv`` chain, or None."""
    if not is_sb3_vec_env(env):
        return None
    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    vecnorm = unwrap_vec_normalize(env)
    return vecnorm if vecnorm is not None and vecnorm.norm_obs else None


def episode_reference(env: Any, i: int = 0) -> np.ndarray:
    """References ``r_0 … r_N`` of sub-environment ``i`` of ``env`` (its current episode): a
    (wrapped) gymnasium env, the native vector env or an SB3 ``VecEnv``.

    Raises:
        RuntimeError: the env has not been reset.
    """
    if is_sb3_vec_env(env):
        ref = env.get_attr("reference_trajectory", indices=[i])[0]
    elif hasattr(env.unwrapped, "reference_trajectories"):
        ref = env.unwrapped.reference_trajectories[i]
    else:
        ref = env.unwrapped.reference_trajectory
    if ref is None:
        raise RuntimeError("the environment has no reference yet: reset it before predict()")
    return np.asarray(ref, dtype=np.float64).reshape(-1)
