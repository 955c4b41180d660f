"""Residual RL over the causal LQT (``--algo residual_lspi``): a zero residual is its base
controller, bit for bit (against the causal LQT the evaluation designs itself, and against
single-env episodes of ``controllers.LQTPolicy`` rolled out here); the base's window is refused
when the agent cannot read it."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from rollout import episode_cost
from test_baselines import _train

import ema_env  # noqa: F401

ENV_ID = "EMADegradation-v0"
LSPI = ("n_envs:2", "n_steps:40")


def _zero(agent) -> None:
    from train.rl.residual import zero_residual

    zero_residual(agent.model)
    assert all(float(p.detach().abs().sum()) == 0.0 for p in agent.model.policy.parameters())


def test_zero_residual_over_a_shorter_base_window_is_that_causal_lqt(tmp_path, monkeypatch):
    """``base_preview_steps``: an agent with a 6-step window over the causal LQT of a 2-step
    window; zeroed, its episode is the one of the causal LQT run on an env with a 2-step window
    (and not the 6-step causal LQT's)."""
    # both sides through the same (Python) stepping of the law: the identity checked here is the
    # residual's; the compiled loop is checked against the Python one in test_rollout_compiled
    monkeypatch.setenv("EMA_COMPILED_ROLLOUTS", "0")
    from train.evaluation import Scenario, evaluate, make_policies
    from train.evaluation.policies import PolicyEntry
    from train.rl.agents import load_agent

    out = tmp_path / "res"
    _train("residual_lspi", out, 2 * 40, *LSPI, "base_preview_steps:2", env=("preview_steps:6",))
    agent = load_agent(out)
    assert agent.residual == ("causal", 1.0, 2)
    assert agent.observation_space.shape == (6 + 7,)
    _zero(agent)
    kw = dict(episode_steps=300, initial_state="random", reference="sine", terminal_cost=True)  # moves every step
    scen = [Scenario("s", "t", kw, 7)]
    base = evaluate(scen, make_policies(["causal"]), env_overrides={"preview_steps": 2}, keep_trajectories=["s"],
                    optimum=False)["trajectories"]["s"]["causal"]
    six = evaluate(scen, make_policies(["causal"]), env_overrides={"preview_steps": 6}, keep_trajectories=["s"],
                   optimum=False)["trajectories"]["s"]["causal"]
    res = evaluate(scen, [PolicyEntry("residual", "agent", agent)], keep_trajectories=["s"],
                   optimum=False)["trajectories"]["s"]["residual"]
    # the base's K_w is zero-padded to the agent's window: the same sums up to their order
    np.testing.assert_allclose(res.U, base.U, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.Z, base.Z, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(six.U - base.U)) > 1e-6  # a 6-step causal LQT acts otherwise: the base is not it


def test_zero_residual_predict_is_the_causal_lqts_episode(tmp_path):
    """The agent's own ``predict`` (the gym API, one env) with its residual zeroed: the causal LQT's
    episode, step for step, across an episode start in the middle of the batch."""
    from controllers import LQTPolicy
    from train.rl.agents import load_agent

    out = tmp_path / "res"
    _train("residual_lspi", out, 2 * 40, *LSPI, env=("preview_steps:5",))
    agent = load_agent(out)
    _zero(agent)
    kw = dict(episode_steps=40, preview_steps=5, initial_state="random", reference="random_steps")
    for seed in (3, 4):  # the second episode starts a fresh frame of the same agent
        env, ref = gym.make(ENV_ID, **kw), gym.make(ENV_ID, **kw)
        assert episode_cost(env, agent, seed) == pytest.approx(episode_cost(ref, LQTPolicy(ref, method="causal"), seed),
                                                               rel=1e-6)


def test_residual_is_validated_before_training_as_its_base_controller(tmp_path):
    """A residual run's first validation is at 0 steps, and (LSPI's zero first policy) its costs
    are the causal LQT's on the same validation episodes, each rolled out here on a single env."""
    import yaml

    from controllers import LQTPolicy
    from train.rl.agents import load_agent

    out = tmp_path / "res0"
    _train("residual_lspi", out, 2 * 40, *LSPI, env=("preview_steps:5",), eval_freq=40)
    assert load_agent(out).residual == ("causal", 1.0, None)
    ev = np.load(out / "evaluations.npz")
    assert ev["timesteps"][0] == 0 and ev["timesteps"][-1] == 80
    cfg = yaml.safe_load((out / "config.yml").read_text())
    kw, seed0 = cfg["eval_env_kwargs"], cfg["eval"]["seed"]
    J = []
    for i in range(ev["results"].shape[1]):
        env = gym.make(ENV_ID, **kw)
        J.append(episode_cost(env, LQTPolicy(env, method="causal"), seed0 + i))
    np.testing.assert_allclose(-ev["results"][0], J, rtol=1e-7)  # float32 actions in the single env
    best = json.loads((out / "best" / "best.json").read_text())
    assert best["J_mean"] <= -float(ev["results"][0].mean())  # the best model is never worse than the base


@pytest.mark.parametrize("hp, message", [
    ("base_preview_steps:7", "base_preview_steps (7) must be <= env_kwargs preview_steps (6)"),
    ("base_preview_steps:-1", "base_preview_steps must be"),
    ("base:mpc", "base must be one of ('causal', 'classical')"),
])
def test_residual_base_that_cannot_be_read_is_refused(tmp_path, run_cli, hp, message):
    code, _, err = run_cli("train", "--algo", "residual_lspi", "-n", "80", "-o", tmp_path / "x",
                           "--env-kwargs", "episode_steps:40", "preview_steps:6", "--hyperparams", hp)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("ema-degradation train: error:"), err
    assert message in lines[0]
    assert not (tmp_path / "x").exists()
