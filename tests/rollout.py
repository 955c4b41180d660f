"""One episode of a policy on a single gymnasium env, for the tests: the policy is called as SB3
calls it (``predict(obs, episode_start=…)``, the first call an episode start), and the cost is
the env's own accounting, ``J = −Σ reward`` (stage utilities and, if enabled, the terminal cost)."""

from __future__ import annotations

import numpy as np


def episode_cost(env, policy, seed) -> float:
    """``J = −Σ reward`` of one episode of ``policy`` on ``env`` reset with ``seed``."""
    obs, _ = env.reset(seed=seed)
    J, start, done = 0.0, True, False
    while not done:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, reward, terminated, truncated, _ = env.step(action)
        J -= float(reward)
        done = terminated or truncated
    return J
