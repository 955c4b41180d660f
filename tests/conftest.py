"""Shared settings of the environment tests (helpers written from the paper: ``paper_model.py``)."""

from __future__ import annotations

import gymnasium as gym
import pytest
from hypothesis import HealthCheck, settings

import ema_env  # noqa: F401  (registers EMADegradation-v0)

settings.register_profile(
    "ema", max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.load_profile("ema")

ENV_ID = "EMADegradation-v0"


@pytest.fixture
def make_env():
    """``gym.make("EMADegradation-v0", **kwargs)``, closed after the test."""
    envs = []

    def _make(**kwargs):
        env = gym.make(ENV_ID, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()

