"""The insulation's ageing term in the env's cost, against a hand computation of Montsinger's rule."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ema_env  # noqa: F401  (registers the ids)
from ema_env.batched import BatchedEMA, run_affine
from ema_env.config import make_config
from ema_env.insulation import InsulationModel, ageing_increment
from ema_env.sb3 import make_sb3_vec_env


def hand_ageing(d_next: float, dt: float, h: float = 10.0) -> float:
    """Seconds at ambient beyond ambient: dt·(2^{d/h} − 1), as the rule is stated."""
    return dt * (2.0 ** (d_next / h) - 1.0)


def hand_utility(z, u, r, zn, Q=4000.0, R=1.0, Q1=1e8):
    e = z[3] - r
    dd = zn[5] - z[5]
    return ((Q * e) * e + (R * u) * u) + (Q1 * dd) * dd


@pytest.mark.parametrize("thermal_model", ["linear", "abs"])
def test_single_env_ageing_is_montsinger(thermal_model):
    env = gym.make("EMADegradation-v0", Q_life=3.0, life_halving=8.0, thermal_model=thermal_model,
                   episode_steps=40, reference="constant")
    env.reset(seed=1, options={"d0": 12.0})
    z = env.unwrapped.state
    for k in range(40):
        a = np.array([0.4 * np.sin(0.3 * k)], dtype=np.float32)
        _, reward, _, _, info = env.step(a)
        zn = info["state"]
        age = hand_ageing(zn[5], 0.01, 8.0)
        assert info["ageing"] == pytest.approx(age, rel=1e-12)
        assert info["ageing_cost"] == pytest.approx(3.0 * age, rel=1e-12)
        U = hand_utility(z, info["u"], info["reference"], zn) + 3.0 * age
        assert reward == pytest.approx(-U, rel=1e-12)
        z = zn


def test_zero_weight_keeps_the_paper_reward_to_the_bit():
    env = gym.make("EMADegradation-v0", episode_steps=200)
    env.reset(seed=3, options={"d0": 4.0})
    z = env.unwrapped.state
    rng = np.random.default_rng(0)
    for _ in range(200):
        _, reward, _, _, info = env.step(rng.uniform(-0.5, 0.5, 1).astype(np.float32))
        zn = info["state"]
        assert reward == -hand_utility(z, info["u"], info["reference"], zn)  # exact
        assert info["ageing"] == pytest.approx(hand_ageing(zn[5], 0.01), rel=1e-12)  # reported all the same
        assert info["ageing_cost"] == 0.0
        z = zn


def test_vector_env_and_sb3_adapter_report_the_same_ageing():
    kw = dict(Q_life=5.0, episode_steps=30, reference="sine")
    single = [gym.make("EMADegradation-v0", **kw) for _ in range(3)]
    for i, e in enumerate(single):
        e.reset(seed=10 + i)
    vec = gym.make_vec("EMADegradation-v0", num_envs=3, vectorization_mode="vector_entry_point", **kw)
    vec.reset(seed=10)
    sb3 = make_sb3_vec_env(3, seed=10, **kw)
    sb3.reset()
    actions = np.array([[0.2], [-0.3], [0.05]], dtype=np.float32)
    for _ in range(30):
        infos1 = [e.step(actions[i])[4] for i, e in enumerate(single)]
        _, rew_v, _, _, info_v = vec.step(actions)
        _, rew_s, _, info_s = sb3.step(actions)
        for i in range(3):
            age = hand_ageing(infos1[i]["state"][5], 0.01)
            assert info_v["ageing"][i] == pytest.approx(age, rel=1e-12)
            assert info_s[i]["ageing"] == pytest.approx(age, rel=1e-12)
            assert info_s[i]["ageing_cost"] == pytest.approx(5.0 * age, rel=1e-12)
            assert rew_v[i] == pytest.approx(-infos1[i]["utility"], rel=1e-12)


def test_compiled_rollout_records_ageing_and_costs_it():
    config = make_config(Q_life=2.0, episode_steps=100, reference="step")
    core = BatchedEMA(config, 2)
    for i in range(2):
        core.seed(i, i)
        core.reset_env(i, options={"d0": 6.0})
    K = np.zeros((1, 1, 6))
    K[0, 0, 3] = 1.0
    out = run_affine(core, K, np.full((2, 1), 0.5), gain_rows=[0, 0])
    age = hand_ageing(out.Z[1:, :, 5], 0.01)
    np.testing.assert_allclose(out.ageing, age, rtol=1e-12)
    J_hand = (out.tracking.sum(0) + out.input.sum(0) + out.degradation.sum(0) + 2.0 * age.sum(0))
    np.testing.assert_allclose(out.J, J_hand, rtol=1e-12)


def test_ageing_seconds_are_the_life_fraction_of_the_insulation_model():
    d = np.linspace(-3.0, 40.0, 50)
    ins = InsulationModel()
    seconds = float(np.sum(ageing_increment(d, 0.01)))
    # class F at 40 °C: one second at ambient is 2^{(40 − 155)/10} seconds at the class temperature
    assert ins.fraction_of_ambient_seconds(seconds) == pytest.approx(
        seconds * 2.0 ** (-11.5) / (3600.0 * 20_000.0), rel=1e-12)
    assert ins.fraction_of_ambient_seconds(seconds) == pytest.approx(ins.extra_consumed(d, 0.01), rel=1e-10)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(Q_life=-1.0), "Q_life"),
    (dict(Q_life="1"), "Q_life"),
    (dict(Q_life=float("nan")), "Q_life"),
    (dict(Q_life=1e13), "Q_life"),
    (dict(life_halving=0.0), "life_halving"),
    (dict(life_halving=0.5), "life_halving"),
    (dict(life_halving=True), "life_halving"),
    (dict(Q_life=1.0, failure_temperature=1e5), "failure_temperature"),
])
def test_bad_ageing_values_are_refused_by_name(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        gym.make("EMADegradation-v0", **kwargs)
