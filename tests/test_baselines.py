"""The learned baselines of the trade-off: Q1-conditioned episodes, ARS with a linear policy, and
residual RL over the causal LQT — checked against the env's documented draws, a single-env
rollout summed here, and the base controller's own episode."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from fast_training import fast_hyperparams_file
from gymnasium.utils import seeding
from rollout import episode_cost

import ema_env  # noqa: F401
from ema_env.config import make_config

ENV_ID = "EMADegradation-v0"


def test_q1_draw_is_seeded_and_observed():
    """Q1 ~ log-uniform in q1_range, drawn after everything else (the rest of the episode is the
    unconditioned one of the same seed), log10 Q1 the last observation entry, and the cost uses it."""
    kw = dict(q1_range=(1e2, 1e10), episode_steps=50)
    env = gym.make(ENV_ID, **kw)
    obs, info = env.reset(seed=12)
    rng, _ = seeding.np_random(12)
    cfg = make_config(**kw)
    cfg.draw_reference(rng)
    cfg.draw_initial_state(rng, None)
    q1 = 10 ** rng.uniform(2.0, 10.0)
    assert info["Q1"] == pytest.approx(q1, rel=1e-15) and obs[-1] == pytest.approx(np.log10(q1), rel=1e-6)
    plain = gym.make(ENV_ID, episode_steps=50)
    obs0, _ = plain.reset(seed=12)
    np.testing.assert_array_equal(obs[:-1], obs0)
    _, reward, *_, step = env.step(np.array([0.5], dtype=np.float32))
    assert step["degradation_cost"] == pytest.approx(q1 * step["delta_d"] ** 2, rel=1e-12)
    again, info2 = gym.make(ENV_ID, **kw).reset(seed=12)
    assert info2["Q1"] == info["Q1"]
    fixed = gym.make(ENV_ID, q1_range=(1e5, 1e5), episode_steps=50)
    o, i = fixed.reset(seed=12)
    assert i["Q1"] == 1e5 and np.array_equal(o[:-1], obs0)  # a single value draws nothing
    with pytest.raises(ValueError, match="q1_range"):
        gym.make(ENV_ID, q1_range=(1e5, 1e2))


def _train(algo: str, out: Path, n: int, *hp: str, env: tuple[str, ...] = (), eval_freq: int = 0) -> None:
    cmd = [sys.executable, "-m", "train", "train", "--algo", algo, "-n", str(n), "-o", str(out),
           "--hyperparams-file", str(fast_hyperparams_file(algo, out.parent)), "--env-kwargs", "episode_steps:40", *env,
           "--eval-freq", str(eval_freq), "--eval-episodes", "2", "--test-episodes", "2", "--checkpoint-freq", "0",
           "--verbose", "0", "--hyperparams", *hp]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr


def test_ars_linear_policy_trains_and_loads(tmp_path):
    from train.rl.agents import load_agent
    from train.rl.fast_actor import numpy_actor

    out = tmp_path / "ars"
    _train("ars", out, 480, "n_delta:2", "n_top:1")
    agent = load_agent(out)
    assert agent.algo == "ars" and type(agent.model).__name__ == "ARS"
    linear = [m for m in agent.model.policy.modules() if m.__class__.__name__ == "Linear"]
    assert len(linear) == 1  # a static linear policy
    metrics = json.loads((out / "metrics.json").read_text())
    for seed, J in zip(metrics["test"]["seeds"], metrics["test"]["final"]["J"]):
        assert episode_cost(gym.make(ENV_ID, episode_steps=40), agent, seed) == pytest.approx(J, rel=1e-5)
    obs = np.random.default_rng(0).normal(size=(8, 7)).astype(np.float32)
    ref, _ = agent.predict(obs)
    np.testing.assert_allclose(numpy_actor(agent)(obs), ref, atol=1e-5)


def test_zero_residual_is_the_base_controller_bit_for_bit(tmp_path):
    """A residual agent whose network outputs exactly zero: its episode is the causal LQT's."""
    import torch

    from train.evaluation import Scenario, evaluate, make_policies
    from train.rl.agents import load_agent

    out = tmp_path / "res"
    _train("residual", out, 96, "learning_starts:32", "batch_size:16", "policy_kwargs:dict(net_arch=[8])")
    agent = load_agent(out)
    assert agent.residual == ("causal", 0.2)
    assert agent.model.observation_space.shape == (8,) and agent.observation_space.shape == (7,)
    with torch.no_grad():
        agent.model.actor.mu.weight.zero_()
        agent.model.actor.mu.bias.zero_()
    kw = dict(episode_steps=300, initial_state="random", reference="random_steps", terminal_cost=True)
    scen = [Scenario("s", "t", kw, 7)]
    base = evaluate(scen, make_policies(["causal"]), keep_trajectories=["s"], optimum=False)
    pols = make_policies([])
    from train.evaluation.policies import PolicyEntry

    res = evaluate(scen, pols + [PolicyEntry("residual", "agent", agent)], keep_trajectories=["s"], optimum=False)
    np.testing.assert_array_equal(res["trajectories"]["s"]["residual"].Z, base["trajectories"]["s"]["causal"].Z)
    np.testing.assert_array_equal(res["trajectories"]["s"]["residual"].U, base["trajectories"]["s"]["causal"].U)


def test_zero_init_residual_agent_starts_as_its_base_controller(tmp_path):
    """With ``zero_init`` (the default) a residual agent before its first gradient step acts as
    the causal LQT, bit for bit; with ``zero_init:False`` its actor's output layer is SB3's random
    initialisation."""
    from train.evaluation import Scenario, evaluate, make_policies
    from train.evaluation.policies import PolicyEntry
    from train.rl.agents import load_agent

    hp = ("learning_starts:1000", "batch_size:16", "policy_kwargs:dict(net_arch=[8])")  # no update in 64 steps
    _train("residual", tmp_path / "zero", 64, *hp)
    _train("residual", tmp_path / "rand", 64, *hp, "zero_init:False")
    zero, rand = load_agent(tmp_path / "zero"), load_agent(tmp_path / "rand")
    assert not rand.model.actor.mu.weight.detach().abs().sum() == 0
    kw = dict(episode_steps=300, initial_state="random", reference="random_steps", terminal_cost=True)
    scen = [Scenario("s", "t", kw, 11)]
    base = evaluate(scen, make_policies(["causal"]), keep_trajectories=["s"], optimum=False)
    res = evaluate(scen, [PolicyEntry("zero", "agent", zero), PolicyEntry("rand", "agent", rand)],
                   keep_trajectories=["s"], optimum=False)
    np.testing.assert_array_equal(res["trajectories"]["s"]["zero"].U, base["trajectories"]["s"]["causal"].U)
    assert not np.array_equal(res["trajectories"]["s"]["rand"].U, base["trajectories"]["s"]["causal"].U)


def test_q1_conditioned_agent_is_evaluated_at_the_scenarios_q1(tmp_path):
    """An agent trained with q1_range runs a scenario with q1_range = (Q1, Q1) of the scenario: the
    evaluation's J is a single env's episode at that Q1 (observing log10 Q1), whose cost is the
    scenario's cost of the same actions (recomputed here from the plain env)."""
    from train.evaluation import Scenario, evaluate
    from train.evaluation.policies import PolicyEntry
    from train.rl.agents import load_agent

    out = tmp_path / "ars_q1"
    _train("ars", out, 160, "n_delta:2", "n_top:1", env=("q1_range:(1e2,1e10)",))
    agent = load_agent(out)
    kw = dict(episode_steps=40, Q1=1e5, initial_state="random", reference="random_steps")
    res = evaluate([Scenario("s", "t", kw, 3)], [PolicyEntry("ars_q1", "agent", agent)],
                   keep_trajectories=["s"], optimum=False)
    row = next(r for r in res["rows"] if r["policy"] == "ars_q1")
    env = gym.make(ENV_ID, q1_range=(1e5, 1e5), **kw)
    plain = gym.make(ENV_ID, **kw)
    obs, _ = env.reset(seed=3)
    plain.reset(seed=3)
    assert obs[-1] == pytest.approx(5.0)
    total, plain_total, done = 0.0, 0.0, False
    while not done:
        a, _ = agent.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        *_, pinfo = plain.step(a)
        total += info["utility"]
        plain_total += pinfo["utility"]
        done = term or trunc
    assert row["J"] == pytest.approx(total, rel=1e-5) and total == pytest.approx(plain_total, rel=1e-12)


def test_critic_burn_in_freezes_the_actor_only():
    """``critic_burn_in`` (Silver et al.'s burn-in): before it every actor parameter is exactly
    its initial value (the zero residual stays zero) while the critic and the entropy coefficient
    learn; after it the actor learns too. Parameters compared with a copy taken before training."""
    import torch

    from ema_env.sb3 import make_sb3_vec_env
    from train.rl.residual import ResidualAction, ResidualSAC, zero_residual_output

    venv = make_sb3_vec_env(n_envs=1, seed=0, episode_steps=40, preview_steps=5)
    env = ResidualAction(venv, venv.config, "causal", 0.2)
    model = ResidualSAC("MlpPolicy", env, critic_burn_in=200, learning_starts=40, batch_size=16, train_freq=4,
                        gradient_steps=4, policy_kwargs=dict(net_arch=[8]), seed=0, device="cpu")
    zero_residual_output(model)

    def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in module.state_dict().items()}

    actor0, critic0, alpha0 = snapshot(model.actor), snapshot(model.critic), model.log_ent_coef.item()
    model.learn(160)
    assert model.num_timesteps == 160 < model.critic_burn_in
    for k, v in model.actor.state_dict().items():
        assert torch.equal(v, actor0[k]), k
    assert any(not torch.equal(v, critic0[k]) for k, v in model.critic.state_dict().items())
    assert model.log_ent_coef.item() != alpha0
    model.learn(120, reset_num_timesteps=False)
    assert model.num_timesteps == 280
    assert model.actor.mu.weight.abs().sum().item() > 0  # the residual left zero after the burn-in
    with pytest.raises(ValueError, match="critic_burn_in"):
        ResidualSAC("MlpPolicy", env, critic_burn_in=-1)


def test_residual_is_validated_before_training_as_its_base_controller(tmp_path):
    """A residual run's first validation is at 0 steps, and (zero_init) its costs are the causal
    LQT's on the same validation episodes, each rolled out here on a single env."""
    import yaml

    from controllers import LQTPolicy

    out = tmp_path / "res0"
    _train("residual", out, 64, "learning_starts:1000", "batch_size:16", "policy_kwargs:dict(net_arch=[8])",
           eval_freq=32)
    ev = np.load(out / "evaluations.npz")
    assert ev["timesteps"].tolist() == [0, 32, 64]
    cfg = yaml.safe_load((out / "config.yml").read_text())
    kw, seed0 = cfg["eval_env_kwargs"], cfg["eval"]["seed"]
    J = []
    for i in range(ev["results"].shape[1]):
        env = gym.make(ENV_ID, **kw)
        J.append(episode_cost(env, LQTPolicy(env, method="causal"), seed0 + i))
    np.testing.assert_allclose(-ev["results"][0], J, rtol=1e-7)  # float32 actions in the single env
    best = json.loads((out / "best" / "best.json").read_text())
    assert best["J_mean"] <= -float(ev["results"][0].mean())  # the best model is never worse than the base
