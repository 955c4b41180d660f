"""The certified optimum on a truncated horizon ("Long horizons" of :mod:`controllers.optimal`:
Clarabel on the first ``K`` steps, the priced tail tracker after, the bound certified on the whole
episode) against the whole episode's solve and the gym environment's own accounting of other plans.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from rollout import episode_cost, plan_cost

import ema_env  # noqa: F401
from controllers import LQTPolicy
from controllers.optimal import TAIL_HORIZON, OptimalControlError, solve_optimal

KW = dict(thermal_model="abs", Q1=0.0, reference="constant", reference_kwargs={"value": 1.0}, episode_steps=2000)
SEED = 3


def _env(**kw):
    env = gym.make("EMADegradation-v0", **{**KW, **kw})
    env.reset(seed=SEED)
    return env


@pytest.mark.parametrize("q_life", [1e3, 1e4])
def test_truncated_horizon_brackets_the_whole_episode(q_life):
    """Solved on 600 of 2000 steps, the bounds bracket the whole episode's certified solve (each
    below the other's plan), both within the tolerance; the plan has all N inputs and its upper
    bound is the env's own cost of them."""
    env = _env(Q_life=q_life)
    short = solve_optimal(env, horizon=600)
    whole = solve_optimal(env)  # N = 2000 <= 2 * TAIL_HORIZON: the whole episode
    assert (short.horizon, whole.horizon) == (600, 2000)
    assert short.gap <= 1e-3 and whole.gap <= 1e-3
    assert short.lower_bound <= whole.upper_bound
    assert whole.lower_bound <= short.upper_bound
    assert short.u.shape == (2000,) and short.z_qp.shape == (2001, 6)
    assert plan_cost(env, SEED, short.u) == pytest.approx(short.upper_bound, rel=1e-6)


def test_truncated_lower_bound_below_env_rollouts():
    """The bound certified on the whole episode holds against the env's cost of perturbed plans
    (perturbed in the head, in the tail and everywhere) and of the exact and classical LQT."""
    env = _env(Q_life=1e3)
    res = solve_optimal(env, horizon=600)
    limit = env.unwrapped.config.action_limit
    rng = np.random.default_rng(1)
    for part in (slice(0, 600), slice(600, None), slice(None)):
        for scale in (1e-4, 1e-2):
            u = res.u.copy()
            u[part] += scale * limit * rng.standard_normal(u[part].size)
            assert plan_cost(env, SEED, np.clip(u, -limit, limit)) >= res.lower_bound
    for pol in (LQTPolicy(env, method="exact"), LQTPolicy(env, method="classical")):
        assert episode_cost(env, pol, SEED) >= res.lower_bound


def test_automatic_horizon_only_where_the_tail_settles():
    """The automatic horizon truncates a long episode with a constant reference, and solves the
    whole episode where the reference still moves after ``TAIL_HORIZON`` steps."""
    N = 2 * TAIL_HORIZON + 10
    res = solve_optimal(_env(Q_life=1e3, episode_steps=N), max_solves=1, gap_tol=1.0)
    assert res.horizon == TAIL_HORIZON
    moving = _env(Q_life=1e3, episode_steps=N, reference="sine", reference_kwargs={})
    res = solve_optimal(moving, max_solves=1, gap_tol=1.0)
    assert res.horizon == N


@pytest.mark.parametrize(
    "kw, extra",
    [
        (dict(thermal_model="linear", Q_life=1e3), {}),
        (dict(Q_life=0.0), {}),
        (dict(Q_life=1e3, Q1=1e2), {}),
        (dict(Q_life=0.0), {"life_budget": 1.0}),
    ],
)
def test_truncated_horizon_refused_where_the_tail_bound_does_not_apply(kw, extra):
    with pytest.raises(ValueError, match="horizon=600"):
        solve_optimal(_env(**kw), horizon=600, **extra)


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, "100"])
def test_horizon_validated(bad):
    with pytest.raises(ValueError, match="horizon must be"):
        solve_optimal(_env(Q_life=1e3), horizon=bad)


def test_truncated_horizon_with_uniform_panels():
    """``panels=P`` groups the head's samples (the tail's are one group each in the certificate):
    a doubling keeps the head's horizon, and the bound holds against the env's cost of the plan
    and of the exact LQT."""
    env = _env(Q_life=1e3)
    with pytest.raises(OptimalControlError) as err:  # a tolerance out of reach: two solves, panels doubled
        solve_optimal(env, horizon=600, panels=2, max_solves=2, gap_tol=1e-9)
    res = err.value.result
    assert [h["n_groups"] for h in res.history] == [1200, 2400]
    assert res.horizon == 600 and res.u.shape == (2000,)
    assert plan_cost(env, SEED, res.u) == pytest.approx(res.upper_bound, rel=1e-6)
    assert episode_cost(env, LQTPolicy(env, method="exact"), SEED) >= res.lower_bound
