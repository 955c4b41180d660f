"""Training rewards in units of the optimum's cost at the episode's ``Q1`` (for agents conditioned
on the trade-off with the env option ``q1_range``).

With ``Q1`` log-uniform over many decades the returns of high-``Q1`` episodes dwarf the others
(the optimum's cost per step grows from 6.3 at ``Q1 = 1e2`` to 355 at ``1e10`` on the episodes
of ``sac.yml``'s env kwargs), so a critic learns those episodes only. Dividing each episode's rewards by a cost scale
``c(Q1)`` that depends on that episode's ``Q1`` alone weighs every ``Q1`` alike and leaves the task
unchanged: for each ``Q1`` the objective is the same return times a positive constant, and the
agent observes ``Q1`` (``log10 Q1``, the raw observation's last entry), so the optimal
conditioned policy is the same.

``c(Q1)`` (:func:`q1_cost_scale`): the exact LQT's optimal cost per step ``J*/N``
(:func:`controllers.optimal_cost`, linear thermal model, no input bound) averaged over a few
episodes of the training distribution, on a grid of one point per decade of ``q1_range`` (both ends
included), interpolated linearly in ``log10 c`` against ``log10 Q1``. The episodes are drawn with
seeds ``SCALE_SEED…``, apart from the training, validation (``20000…``) and held-out (``10000…``)
seeds. Hyperparameter ``q1_reward_scale: true`` (:class:`Q1RewardScale` over ``VecMonitor``, so
the monitor keeps the raw returns).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ema_env.config import EnvConfig, make_config

__all__ = ["SCALE_EPISODES", "SCALE_SEED", "Q1CostScale", "Q1RewardScale", "q1_cost_scale"]

#: Seeds of the episodes the scale is computed on (not a training, validation or held-out seed).
SCALE_SEED = 30000
#: Episodes per grid point.
SCALE_EPISODES = 4


class Q1CostScale:
    """``c(Q1)``: piecewise linear in ``log10 c`` against ``log10 Q1`` through the grid points
    (held constant outside the grid)."""

    def __init__(self, log10_q1: np.ndarray, cost_per_step: np.ndarray) -> None:
        self.log10_q1 = np.asarray(log10_q1, dtype=np.float64)
        self.cost_per_step = np.asarray(cost_per_step, dtype=np.float64)
        if self.log10_q1.ndim != 1 or self.log10_q1.shape != self.cost_per_step.shape or self.log10_q1.size < 1:
            raise ValueError("log10_q1 and cost_per_step must be 1-D arrays of the same length >= 1")
        if not (np.all(np.isfinite(self.cost_per_step)) and np.all(self.cost_per_step > 0)):
            raise ValueError(f"cost_per_step must be finite and > 0, got {self.cost_per_step}")
        self._log_c = np.log10(self.cost_per_step)

    def __call__(self, log10_q1: np.ndarray) -> np.ndarray:
        """``c`` for an array of ``log10 Q1``."""
        return 10.0 ** np.interp(np.asarray(log10_q1, dtype=np.float64), self.log10_q1, self._log_c)


def q1_cost_scale(config: EnvConfig, episodes: int = SCALE_EPISODES, seed: int = SCALE_SEED) -> Q1CostScale:
    """The cost scale (module docstring) of a ``config`` with ``q1_range``.

    Raises:
        ValueError: ``config`` has no ``q1_range``; ``episodes`` < 1.
    """
    from controllers import optimal_cost

    if config.q1_range is None:
        raise ValueError("q1_reward_scale needs env_kwargs with q1_range (Q1 drawn per episode)")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    lo, hi = np.log10(config.q1_range)
    grid = np.linspace(lo, hi, max(2, int(np.ceil(hi - lo)) + 1)) if hi > lo else np.array([lo])
    kwargs: dict[str, Any] = {**config.kwargs, "q1_range": None, "thermal_model": "linear"}
    N = config.episode_steps
    cost = np.zeros(grid.size)
    for j, q in enumerate(grid):
        cfg = make_config(**{**kwargs, "Q1": float(10.0**q)})
        total = 0.0
        for e in range(episodes):
            rng, _ = seeding.np_random(seed + e)
            reference = cfg.draw_reference(rng)
            z0 = cfg.draw_initial_state(rng, None)
            total += optimal_cost(cfg.model, cfg.weights, reference[: N + 1], z0)
        cost[j] = total / (episodes * N)
    return Q1CostScale(grid, cost)


class Q1RewardScale(VecEnvWrapper):
    """Training rewards divided by ``c(Q1)`` of each env's current episode, read from the raw
    observation's entry ``column`` (``log10 Q1``) at the episode's start."""

    def __init__(self, venv: VecEnv, scale: Q1CostScale, column: int) -> None:
        super().__init__(venv)
        self.scale = scale
        self.column = int(column)
        self._c = np.ones(venv.num_envs)

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        self._c = self.scale(np.asarray(obs)[:, self.column])
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        rewards = (np.asarray(rewards, dtype=np.float64) / self._c).astype(np.asarray(rewards).dtype)
        ended = np.flatnonzero(dones)
        if ended.size:  # the next episode's log10 Q1 is in the reset observation
            self._c[ended] = self.scale(np.asarray(obs)[ended, self.column])
        return obs, rewards, dones, infos
