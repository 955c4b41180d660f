"""Shared settings of the environment tests (helpers written from the paper: ``paper_model.py``)."""

from __future__ import annotations

import os
import sys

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


@pytest.fixture
def run_cli(capsys, monkeypatch):
    """The console script in this process: ``sys.argv`` set as the shell sets it (the commands
    record it as provenance), then ``train.cli.main()``. Returns ``(exit status, stdout, stderr)``."""
    from train.cli import main

    def _run(*args):
        capsys.readouterr()  # what the test printed before is not the command's
        monkeypatch.setattr(sys, "argv", ["ema-degradation", *map(str, args)])
        code = main()
        out, err = capsys.readouterr()
        return code, out, err

    return _run
