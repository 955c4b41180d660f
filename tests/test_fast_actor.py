"""The numpy copy of an agent's deterministic actor equals Stable-Baselines3's own predict."""

from __future__ import annotations

import numpy as np
import pytest
import torch.nn as nn
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.vec_env import VecNormalize

from ema_env.sb3 import make_sb3_vec_env
from train.rl.agents import TrainedAgent
from train.rl.fast_actor import numpy_actor


def _agent(cls, policy_kwargs=None, **kw):
    venv = VecNormalize(make_sb3_vec_env(n_envs=1, seed=0, episode_steps=50, preview_steps=3))
    model = cls("MlpPolicy", venv, seed=0, policy_kwargs=policy_kwargs, **kw)
    rng = np.random.default_rng(0)
    venv.obs_rms.mean[:] = rng.normal(size=venv.obs_rms.mean.shape)
    venv.obs_rms.var[:] = rng.uniform(0.1, 10.0, size=venv.obs_rms.var.shape)
    venv.training = False
    return TrainedAgent(model, venv, {"algo": cls.__name__.lower(), "env_kwargs": {"preview_steps": 3}})


@pytest.mark.parametrize("cls, kwargs", [
    (SAC, {}),
    (TD3, {}),
    (PPO, {"n_steps": 64, "batch_size": 64}),
    (SAC, {"policy_kwargs": {"net_arch": [32, 16]}}),
    (PPO, {"n_steps": 64, "batch_size": 64, "policy_kwargs": {"activation_fn": nn.ReLU, "net_arch": [8]}}),
])
def test_numpy_actor_equals_predict(cls, kwargs, monkeypatch):
    """The copy gives SB3's actions on observations it was not checked on, without calling torch:
    after it is built, SB3's predict is made to fail, so a silent fallback would be caught."""
    agent = _agent(cls, **kwargs)
    act = numpy_actor(agent)
    rng = np.random.default_rng(1)
    obs = (rng.normal(size=(64, agent.observation_space.shape[0])) * 3).astype(np.float32)
    ref, _ = agent.model.predict(agent.normalizer.normalize_obs(obs), deterministic=True)

    def no_torch(*args, **kwargs):
        raise AssertionError("the numpy actor called SB3's predict")

    monkeypatch.setattr(agent.model, "predict", no_torch)
    monkeypatch.setattr(agent.model.policy, "forward", no_torch)
    np.testing.assert_allclose(act(obs), ref, rtol=0, atol=1e-5)


def test_unknown_architecture_falls_back_to_predict():
    agent = _agent(SAC, policy_kwargs={"activation_fn": nn.ELU})
    act = numpy_actor(agent)
    obs = np.random.default_rng(2).normal(size=(5, agent.observation_space.shape[0])).astype(np.float32)
    ref, _ = agent.predict(obs, deterministic=True)
    np.testing.assert_array_equal(act(obs), np.asarray(ref, dtype=np.float64))  # SB3's own answer, bit for bit
