"""Shared settings of the environment tests (helpers written from the paper: ``paper_model.py``)."""

from __future__ import annotations

import os

# pytest -n 2 on two cores: a multi-threaded OpenBLAS per worker oversubscribes the cores, and its
# busy-waiting makes small products (the batched expm of the "abs" model) 10-100x slower. Set
# before numpy is first imported; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import ema_env  # noqa: F401, E402  (registers EMADegradation-v0)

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

