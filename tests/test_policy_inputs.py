"""What the SB3-style policies accept in ``predict``: finite observations, ``episode_start`` of the
observation's batch, and episodes they can follow.

The references are independent of the policy under test: a freshly built policy told
``episode_start=True`` (its documented use), the env's own reference trajectories, and the same
policy driven with an explicit ``episode_start``.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ema_env  # noqa: F401  (registers the id)
from controllers import LQTPolicy, MPCPolicy
from ema_env.sb3 import make_sb3_vec_env
from train.rl.agents import load_agent

ENV_ID = "EMADegradation-v0"
SAC = Path(__file__).resolve().parents[1] / "train" / "pretrained" / "sac"
KW = dict(episode_steps=60, reference="random_steps", initial_state="random")

#: (method, horizon) of LQTPolicy whose design depends on the episode's reference
DESIGNED = [("exact", "finite"), ("paper", "finite"), ("classical", "finite"), ("exact", "infinite")]
ALL_METHODS = [("exact", "finite"), ("paper", "finite"), ("causal", "infinite"), ("classical", "finite")]


def _lqt(env, spec):
    return LQTPolicy(env, method=spec[0], horizon=spec[1])


def _mpc(env):
    return MPCPolicy(env, horizon=10)


@pytest.fixture(scope="module")
def sac_agent():
    return load_agent(SAC)


# ------------------------------------------------------------------ non-finite observations
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("spec", ALL_METHODS, ids=lambda s: "-".join(s))
def test_lqt_refuses_non_finite_observation(spec, bad):
    env = gym.make(ENV_ID, **KW)
    obs, _ = env.reset(seed=0)
    pol = _lqt(env, spec)
    broken = obs.copy()
    broken[3] = bad
    with pytest.raises(ValueError, match=r"observation has non-finite entries .*at rows \[0\]"):
        pol.predict(broken, episode_start=np.array([True]))
    # nothing was consumed: the next (good) call acts as a fresh policy's first call
    a, _ = pol.predict(obs, episode_start=np.array([True]))
    ref, _ = _lqt(env, spec).predict(obs, episode_start=np.array([True]))
    assert np.isfinite(a).all()
    np.testing.assert_array_equal(a, ref)


def test_lqt_names_the_rows_of_a_batch():
    venv = make_sb3_vec_env(n_envs=3, seed=0, **KW)
    obs = venv.reset()
    obs[1, 5] = np.nan
    obs[2, 0] = np.inf
    with pytest.raises(ValueError, match=r"at rows \[1, 2\]"):
        LQTPolicy(venv, "exact").predict(obs, episode_start=np.ones(3, dtype=bool))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_mpc_refuses_non_finite_observation(bad):
    env = gym.make(ENV_ID, **KW)
    obs, _ = env.reset(seed=0)
    broken = obs.copy()
    broken[2] = bad
    with pytest.raises(ValueError, match=r"observation has non-finite entries .*at rows \[0\]"):
        _mpc(env).predict(broken, episode_start=np.array([True]))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_trained_agent_refuses_non_finite_observation(sac_agent, bad):
    obs = np.zeros((2, sac_agent.observation_space.shape[0]), dtype=np.float32)
    obs[1, 7] = bad
    with pytest.raises(ValueError, match=r"observation has non-finite entries .*at rows \[1\]"):
        sac_agent.predict(obs, deterministic=True)


# ------------------------------------------------------------------ reset without episode_start
@pytest.mark.parametrize("make", [*(lambda e, s=s: _lqt(e, s) for s in DESIGNED), _mpc],
                         ids=[*("-".join(s) for s in DESIGNED), "mpc"])
def test_reset_without_episode_start_acts_on_the_new_episode(make):
    """After ``env.reset(seed=1)`` the policy that is not told acts as the same policy told with
    ``episode_start`` (exactly), and an analytic LQT as a freshly built one (the MPC's OSQP
    solvers keep their adapted step sizes across episodes, so a fresh MPC agrees only to the
    solver's tolerance)."""
    env = gym.make(ENV_ID, **KW)
    told, untold = make(env), make(env)
    obs, _ = env.reset(seed=0)
    for k in range(25):
        a, _ = told.predict(obs, episode_start=np.array([k == 0]))
        b, _ = untold.predict(obs, episode_start=np.array([k == 0]))
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
    old_ref = np.array(env.unwrapped.reference_trajectory)
    obs, _ = env.reset(seed=1)
    assert not np.array_equal(old_ref, env.unwrapped.reference_trajectory)  # the episode really differs
    fresh = make(env)
    for k in range(20):
        a, _ = untold.predict(obs)
        b, _ = told.predict(obs, episode_start=np.array([k == 0]))
        c, _ = fresh.predict(obs, episode_start=np.array([k == 0]))
        np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-6 if isinstance(fresh, LQTPolicy) else 2e-3)
        obs, *_ = env.step(a)


def test_vector_row_reset_without_episode_start_equals_the_explicit_start():
    """Native vector env, one row reset with reset_mask: the policy that is not told acts as the
    one that is told (episode_start for that row only)."""
    n = 3
    vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                       **KW)
    told, untold = LQTPolicy(vec, "exact"), LQTPolicy(vec, "exact")
    obs, _ = vec.reset(seed=3)
    for k in range(15):
        start = np.full(n, k == 0)
        a, _ = told.predict(obs, episode_start=start)
        b, _ = untold.predict(obs, episode_start=start)
        np.testing.assert_array_equal(a, b)
        obs, *_ = vec.step(a)
    before = vec.unwrapped.reference_trajectories[1].copy()
    obs, _ = vec.reset(seed=[None, 77, None], options={"reset_mask": np.array([False, True, False])})
    assert not np.array_equal(before, vec.unwrapped.reference_trajectories[1])
    a, _ = told.predict(obs, episode_start=np.array([False, True, False]))
    b, _ = untold.predict(obs)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6)


def test_sb3_vec_env_reset_without_episode_start_equals_a_fresh_policy():
    venv = make_sb3_vec_env(n_envs=2, seed=5, **KW)
    pol = LQTPolicy(venv, "exact")
    obs = venv.reset()
    for k in range(10):
        a, _ = pol.predict(obs, episode_start=np.full(2, k == 0))
        obs, *_ = venv.step(a)
    venv.seed(6)
    obs = venv.reset()
    a, _ = pol.predict(obs)
    b, _ = LQTPolicy(venv, "exact").predict(obs, episode_start=np.ones(2, dtype=bool))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


@pytest.mark.parametrize("make", [lambda e: LQTPolicy(e, "exact"), _mpc], ids=["lqt", "mpc"])
def test_steps_the_policy_did_not_see_are_refused(make):
    env = gym.make(ENV_ID, **KW)
    pol = make(env)
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs, episode_start=np.array([True]))
    env.step(a)
    obs, *_ = env.step(a)  # a step without predict: the policy is one step behind
    with pytest.raises(RuntimeError, match=r"step 2 of its episode but the policy has acted 1 times"):
        pol.predict(obs)
    # an explicit start takes the episode up at the env's step: the action of a fresh policy
    a, _ = pol.predict(obs, episode_start=np.array([True]))
    b, _ = make(env).predict(obs, episode_start=np.array([True]))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_a_policy_started_mid_episode_takes_it_up_at_the_env_step():
    """A policy built while the episode runs acts as the one that followed it from the start."""
    env = gym.make(ENV_ID, **KW)
    follower = LQTPolicy(env, "exact")
    obs, _ = env.reset(seed=2)
    for k in range(12):
        a, _ = follower.predict(obs, episode_start=np.array([k == 0]))
        obs, *_ = env.step(a)
    a, _ = follower.predict(obs)
    b, _ = LQTPolicy(env, "exact").predict(obs, episode_start=np.array([True]))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6)


# ------------------------------------------------------------------ episode_start's shape
BAD_STARTS = [np.ones(3, dtype=bool), np.ones((2, 1), dtype=bool), np.array([0.5, 1.0]), np.array(["a", "b"]),
              np.array(True), np.array([2, 0])]


@pytest.mark.parametrize("first", [True, False], ids=["first_call", "later_call"])
@pytest.mark.parametrize("bad", BAD_STARTS, ids=lambda b: f"{b.dtype.name}{b.shape}")
@pytest.mark.parametrize("kind", ["lqt", "mpc", "agent"])
def test_wrong_episode_start_is_refused(kind, bad, first, sac_agent):
    if kind == "agent":
        pol = sac_agent
        obs = np.zeros((2, pol.observation_space.shape[0]), dtype=np.float32)
    else:
        venv = make_sb3_vec_env(n_envs=2, seed=0, **KW)
        obs = venv.reset()
        pol = LQTPolicy(venv, "exact") if kind == "lqt" else _mpc(venv)
    if not first:
        pol.predict(obs, episode_start=np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match=r"episode_start must be booleans of shape \(2,\)"):
        pol.predict(obs, episode_start=bad)


def test_good_episode_starts_are_accepted():
    env = gym.make(ENV_ID, **KW)
    obs, _ = env.reset(seed=0)
    for start in (np.array([True]), True, np.array(True), [1], np.array([1], dtype=np.int8)):
        a, _ = LQTPolicy(env, "exact").predict(obs, episode_start=start)
        assert a.shape == (1,)
