"""Noisy outputs instead of the state (``observation="output"``): the env against a reconstruction
of its documented draws and dynamics, the single, vector and SB3 envs against each other, and
the LQG (LQTPolicy with a Kalman filter) against the full-information LQT and through the
batched evaluation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

import ema_env  # noqa: F401
from controllers import LQTPolicy, NotDetectableError
from ema_env.config import make_config
from ema_env.sb3 import make_sb3_vec_env
from ema_env.sensors import DEFAULT_SENSOR_STD, SENSOR_NAMES
from train.evaluation import Scenario, evaluate, make_policies

ENV_ID = "EMADegradation-v0"
KW = dict(observation="output", episode_steps=200, initial_state="random", process_noise=0.02,
          temperature_noise=1e-4, reference="sine", reference_kwargs={"period": 2.0})


def test_output_observation_and_noise_follow_the_documented_draws():
    """Reference, initial state, then v_0 … v_N ((N+1) × p, σ per sensor) and [w_k, w_d,k] (N × 2):
    y_k = C z_k + v_k, z_{k+1} = A z_k + B (u_k + w_k) + e_d w_d,k, the cost that of the true state
    with the commanded input."""
    env = gym.make(ENV_ID, **KW)
    obs, info = env.reset(seed=4)
    cfg = make_config(**KW)
    rng, _ = seeding.np_random(4)
    r = cfg.draw_reference(rng)
    z = cfg.draw_initial_state(rng, None)
    sens = ("i_m", "theta_l", "d")
    sigma = np.array([DEFAULT_SENSOR_STD[s] for s in sens])
    v = rng.standard_normal((201, 3)) * sigma
    w = rng.standard_normal((200, 2)) * np.array([0.02, 1e-4])
    idx = [SENSOR_NAMES.index(s) for s in sens]
    m = env.unwrapped.model
    assert obs.shape == (4,) == env.observation_space.shape
    np.testing.assert_allclose(obs[:3], z[idx] + v[0], rtol=1e-6)  # float32 observation
    assert obs[3] == pytest.approx(r[0])
    np.testing.assert_array_equal(info["state"], z)
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, size=(200, 1)).astype(np.float32)
    for k in range(200):
        u = float(actions[k, 0]) * 50.0
        zn = m.A @ z + m.B[:, 0] * (u + w[k, 0])
        zn[5] += w[k, 1]
        obs, reward, term, trunc, info = env.step(actions[k])
        # 1e-10: summation orders differ by ~2e-12 (numpy 2.4); a wrong draw differs by ~1e-4
        np.testing.assert_allclose(info["state"], zn, rtol=1e-10, atol=1e-10)
        U = 4000.0 * (z[3] - r[k]) ** 2 + u**2 + 1e8 * (zn[5] - z[5]) ** 2
        assert reward == pytest.approx(-U, rel=1e-10)
        np.testing.assert_allclose(obs[:3], zn[idx] + v[k + 1], rtol=1e-6, atol=1e-9)
        z = zn
    assert trunc and obs in env.observation_space


def test_single_vector_and_sb3_envs_draw_the_same_noise():
    seeds = [7, 8, 9]
    single = []
    for s in seeds:
        env = gym.make(ENV_ID, **KW)
        o, _ = env.reset(seed=s)
        traj = [o]
        for _ in range(30):
            o, *_ = env.step(np.array([0.1], dtype=np.float32))
            traj.append(o)
        single.append(np.array(traj))
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **KW)
    o, _ = vec.reset(seed=seeds)
    traj = [o]
    for _ in range(30):
        o, *_ = vec.step(np.full((3, 1), 0.1, dtype=np.float32))
        traj.append(o)
    traj = np.array(traj)
    sb3 = make_sb3_vec_env(3, seed=7, **KW)
    o3 = [sb3.reset()]
    for _ in range(30):
        o3.append(sb3.step(np.full((3, 1), 0.1, dtype=np.float32))[0])
    o3 = np.array(o3)
    for i in range(3):
        np.testing.assert_array_equal(traj[:, i], single[i])
        np.testing.assert_array_equal(o3[:, i], single[i])


def test_defaults_keep_the_state_observation_and_draw_nothing():
    a = gym.make(ENV_ID)
    b = gym.make(ENV_ID, observation="state", process_noise=0.0)
    oa, _ = a.reset(seed=1)
    ob, _ = b.reset(seed=1)
    np.testing.assert_array_equal(oa, ob)
    assert a.observation_space.shape == (7,)
    for _ in range(5):
        np.testing.assert_array_equal(a.step(np.array([0.3], dtype=np.float32))[0],
                                      b.step(np.array([0.3], dtype=np.float32))[0])


@pytest.mark.parametrize("kwargs, match", [
    ({"observation": "partial"}, "observation"),
    ({"observation": "output", "sensors": ["speed"]}, "unknown sensor"),
    ({"observation": "output", "sensors": ["i_m", "i_m"]}, "repeat"),
    ({"observation": "output", "sensors": []}, "at least one"),
    ({"sensors": ["i_m"]}, "observation='output'"),
    ({"observation": "output", "sensor_noise": {"theta_m": 0.1}}, "not among the sensors"),
    ({"observation": "output", "sensor_noise": {"d": -1.0}}, r"sensor_noise\['d'\]"),
    ({"process_noise": -0.1}, "process_noise"),
    ({"temperature_noise": float("nan")}, "temperature_noise"),
])
def test_bad_measurement_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


# ------------------------------------------------------------------ the LQG through LQTPolicy
def _rollout(env, pol, seed):
    obs, _ = env.reset(seed=seed)
    actions, states, ret, start, done = [], [], 0.0, True, False
    while not done:
        a, _ = pol.predict(obs, episode_start=np.array([start]))
        start = False
        obs, rew, term, trunc, info = env.step(a)
        actions.append(a[0])
        states.append(info["state"])
        ret += rew
        done = term or trunc
    return np.array(actions), np.array(states), ret


def test_lqg_without_noise_and_with_every_sensor_is_the_lqt():
    base = dict(episode_steps=150, initial_state="random", reference="square", reference_kwargs={"period": 1.0})
    full = gym.make(ENV_ID, **base)
    out = gym.make(ENV_ID, **base, observation="output", sensors=list(SENSOR_NAMES), sensor_noise=[0.0] * 6)
    a_lqt, z_lqt, J_lqt = _rollout(full, LQTPolicy(full), 3)
    a_lqg, z_lqg, J_lqg = _rollout(out, LQTPolicy(out, estimator="kalman"), 3)
    np.testing.assert_allclose(a_lqg, a_lqt, rtol=0, atol=1e-5)  # σ floor 1e-6: the estimate is y to ~1e-6
    assert J_lqg == pytest.approx(J_lqt, rel=1e-5)


def test_policy_refuses_a_missing_or_impossible_estimator():
    out = gym.make(ENV_ID, observation="output")
    with pytest.raises(ValueError, match="estimator='kalman'"):
        LQTPolicy(out)
    with pytest.raises(ValueError, match="observation='output'"):
        LQTPolicy(gym.make(ENV_ID), estimator="kalman")
    blind = gym.make(ENV_ID, observation="output", sensors=["i_m", "theta_l"])
    with pytest.raises(NotDetectableError, match=r"'i_m', 'theta_l'"):
        LQTPolicy(blind, estimator="kalman", kalman="steady", kalman_structure="augmented")
    LQTPolicy(blind, estimator="kalman", kalman="steady")  # the 5-state filter with d propagated: exists


def test_batched_lqg_in_the_evaluation_equals_the_policy_on_one_env():
    """The evaluation's batched filter (one for all rows) gives the per-env LQTPolicy's episode;
    the price of measuring less is J / J* > 1, and the estimation RMSE is reported."""
    kw = dict(KW, episode_steps=300, terminal_cost=True)
    res = evaluate([Scenario("s", "t", kw, 5)], make_policies(["exact", "paper"]), keep_trajectories=["s"])
    rows = {r["policy"]: r for r in res["rows"]}
    env = gym.make(ENV_ID, **{**kw, "observation_dtype": np.float64})
    _, states, ret = _rollout(env, LQTPolicy(env, estimator="kalman"), 5)
    ep = res["trajectories"]["s"]["exact"]
    np.testing.assert_allclose(ep.Z[1:], states, rtol=1e-5, atol=1e-6)  # the policy's float32 actions
    assert rows["exact"]["J"] == pytest.approx(-ret, rel=1e-4)
    assert rows["exact"]["J_ratio"] > 1.0  # J* is the full-information optimum
    for name in SENSOR_NAMES:
        assert rows["exact"][f"est_rmse_{name}"] > 0
    err = ep.estimates - ep.Z[:-1]
    assert rows["exact"]["est_rmse_d"] == pytest.approx(np.sqrt(np.mean(err[:, 5] ** 2)))


def test_rows_out_of_step_read_their_own_noise():
    """Rows at different steps (a row held for 5 steps): each row's noisy observations are those
    of a single env of the same seed (the batched core reads noise by a gather then, not a slice)."""
    from ema_env.batched import BatchedEMA

    b = BatchedEMA(make_config(**KW), 2)
    for i, s in enumerate((7, 8)):
        b.seed(i, s)
        b.reset_env(i)
    rows = {0: [], 1: []}
    for t in range(20):
        active = np.array([True, t >= 5])
        b.step(np.full(2, float(np.float32(0.1))), active=active)  # the env parses float32 actions
        obs = b.observe()
        for i in (0, 1):
            if active[i]:
                rows[i].append(obs[i])
    for i, s in enumerate((7, 8)):
        env = gym.make(ENV_ID, **KW)
        env.reset(seed=s)
        ref = [env.step(np.array([0.1], dtype=np.float32))[0] for _ in range(len(rows[i]))]
        np.testing.assert_array_equal(np.array(rows[i]), np.array(ref))


def test_mpc_on_a_kalman_estimate_without_noise_is_the_mpc():
    """MPCPolicy(estimator="kalman") with every sensor and no noise plans from the state itself:
    the same inputs as the MPC on the state (up to the filter's σ floor); without an estimator
    it refuses an output env."""
    from controllers import MPCPolicy

    base = dict(episode_steps=120, initial_state="random", reference="square", reference_kwargs={"period": 1.0},
                thermal_model="abs")
    full = gym.make(ENV_ID, **base)
    out = gym.make(ENV_ID, **base, observation="output", sensors=list(SENSOR_NAMES), sensor_noise=[0.0] * 6)
    a_mpc, _, J_mpc = _rollout(full, MPCPolicy(full, horizon=20), 5)
    a_est, _, J_est = _rollout(out, MPCPolicy(out, horizon=20, estimator="kalman"), 5)
    np.testing.assert_allclose(a_est, a_mpc, rtol=0, atol=1e-4)
    assert J_est == pytest.approx(J_mpc, rel=1e-4)
    with pytest.raises(ValueError, match="estimator='kalman'"):
        MPCPolicy(out)
    with pytest.raises(ValueError, match="observation='output'"):
        MPCPolicy(full, estimator="kalman")
