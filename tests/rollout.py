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


def plan_cost(env, seed, actions) -> float:
    """``J = −Σ reward`` of the gym env reset with ``seed`` and stepped with ``actions`` (rad, as
    float32 actions of the env's action space)."""
    env.reset(seed=seed)
    limit = env.unwrapped.config.action_limit
    J = 0.0
    for a in actions:
        _, rew, term, trunc, _ = env.step(np.array([a / limit], dtype=np.float32))
        J -= float(rew)
        if term or trunc:
            break
    return J


def closed_loop(ctl, cfg, r, z0):
    """An MPC controller (``ctl.control(k, z)``) on the env's model, one step at a time from
    ``z0`` with the reference ``r``; returns ``(J as the env accounts it, inputs)``
    (:func:`controllers.optimal.simulate_inputs`)."""
    from controllers.optimal import simulate_inputs

    ctl.reset(r)
    N = cfg.episode_steps
    z = np.array(z0, dtype=float)
    U = np.empty(N)
    for k in range(N):
        U[k] = ctl.control(k, z)
        z = cfg.model.step(z, U[k])
    J, _, _ = simulate_inputs(cfg, U, r, z0)
    return J, U


def env_rollout(kw, seed, **mpc_kwargs):
    """``J = −Σ reward`` and ``Σ info["ageing"]`` of the MPC on ``gym.make(**kw)``'s episode."""
    import gymnasium as gym

    import ema_env  # noqa: F401
    from controllers.mpc import MPCPolicy

    env = gym.make("EMADegradation-v0", **kw)
    pol = MPCPolicy(env, **mpc_kwargs)
    obs, _ = env.reset(seed=seed)
    J = age = 0.0
    start = True
    while True:
        a, _ = pol.predict(obs, episode_start=np.array([start]))
        start = False
        obs, rew, term, trunc, info = env.step(a)
        J -= rew
        age += info["ageing"]
        if term or trunc:
            return J, age, pol
