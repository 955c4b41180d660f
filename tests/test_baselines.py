"""The learned baselines of the trade-off: Q1-conditioned episodes and ARS with a linear policy —
checked against the env's documented draws and a single-env rollout summed here (residual RL over
the causal LQT: tests/test_residual.py)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from fast_training import fast_hyperparams_file, run_in_process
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
    """A fast ``ema-degradation train`` of ``algo`` into ``out``, in this process."""
    code, stdout, stderr = run_in_process(
        "train", "--algo", algo, "-n", str(n), "-o", str(out),
        "--hyperparams-file", str(fast_hyperparams_file(algo, out.parent)), "--env-kwargs", "episode_steps:40", *env,
        "--eval-freq", str(eval_freq), "--eval-episodes", "2", "--test-episodes", "2", "--checkpoint-freq", "0",
        "--verbose", "0", "--hyperparams", *hp)
    assert code == 0, stdout + stderr


def _held_out_costs_and_numpy_actor_are_the_agents(out: Path, agent, **env_kwargs) -> None:
    """The run's held-out costs are single-env rollouts of the loaded agent (on the env of
    ``episode_steps=40`` and ``env_kwargs``); its numpy actor is it."""
    from train.rl.fast_actor import numpy_actor

    metrics = json.loads((out / "metrics.json").read_text())
    env = gym.make(ENV_ID, episode_steps=40, **env_kwargs)
    for seed, J in zip(metrics["test"]["seeds"], metrics["test"]["final"]["J"]):
        assert episode_cost(env, agent, seed) == pytest.approx(J, rel=1e-5)
    obs = np.random.default_rng(0).normal(size=(8, env.observation_space.shape[0])).astype(np.float32)
    ref, _ = agent.predict(obs)
    np.testing.assert_allclose(numpy_actor(agent)(obs), ref, atol=1e-5)


def test_ars_linear_policy_trains_and_loads(tmp_path):
    from sb3_contrib import ARS

    from train.rl.agents import load_agent

    out = tmp_path / "ars"
    _train("ars", out, 480, "n_delta:2", "n_top:1", "n_envs:4")
    agent = load_agent(out)
    assert agent.algo == "ars" and isinstance(agent.model, ARS)
    linear = [m for m in agent.model.policy.modules() if m.__class__.__name__ == "Linear"]
    assert len(linear) == 1  # a static linear policy
    _held_out_costs_and_numpy_actor_are_the_agents(out, agent)


def test_q1_conditioned_agent_is_evaluated_at_the_scenarios_q1(tmp_path):
    """An agent trained with q1_range runs a scenario with q1_range = (Q1, Q1) of the scenario: the
    evaluation's J is a single env's episode at that Q1 (observing log10 Q1), whose cost is the
    scenario's cost of the same actions (recomputed here from the plain env)."""
    import torch

    from train.evaluation import Scenario, evaluate
    from train.evaluation.policies import PolicyEntry
    from train.rl.agents import load_agent

    out = tmp_path / "ars_q1"
    _train("ars", out, 160, "n_delta:2", "n_top:1", "n_envs:4", env=("q1_range:(1e2,1e10)",))
    agent = load_agent(out)
    with torch.no_grad():  # make the policy depend on log10 Q1 (the last input) for sure
        [lin] = [m for m in agent.model.policy.modules() if isinstance(m, torch.nn.Linear)]
        lin.weight[0, -1] = 0.5
    kw = dict(episode_steps=40, initial_state="random", reference="random_steps")
    # the same episode at two Q1: one batched group of the evaluation, two different episodes of the agent
    scen = [Scenario(f"s{q:g}", "t", {**kw, "Q1": q}, 3) for q in (1e5, 1e9)]
    res = evaluate(scen, [PolicyEntry("ars_q1", "agent", agent)], keep_trajectories=[s.name for s in scen],
                   optimum=False)
    actions = []
    for sc, q in zip(scen, (1e5, 1e9)):
        row = next(r for r in res["rows"] if r["policy"] == "ars_q1" and r["scenario"] == sc.name)
        env = gym.make(ENV_ID, q1_range=(q, q), **kw)
        plain = gym.make(ENV_ID, Q1=q, **kw)
        obs, _ = env.reset(seed=3)
        plain.reset(seed=3)
        assert obs[-1] == pytest.approx(np.log10(q))
        total, plain_total, done, U = 0.0, 0.0, False, []
        while not done:
            a, _ = agent.predict(obs)
            U.append(float(a[0]))
            obs, _, term, trunc, info = env.step(a)
            *_, pinfo = plain.step(a)
            total += info["utility"]
            plain_total += pinfo["utility"]
            done = term or trunc
        assert row["J"] == pytest.approx(total, rel=1e-5) and total == pytest.approx(plain_total, rel=1e-12)
        actions.append(U)
    assert not np.allclose(actions[0], actions[1])  # the agent acted on each scenario's Q1


def test_common_episodes_give_every_ars_candidate_of_an_iteration_the_same_episode():
    """ARS with common random numbers: the initial observations of every reset an iteration's
    candidates make are those of one seeded single env (gymnasium's reset with the iteration's
    seed), the same for all candidates, and new each iteration."""
    from sb3_contrib import ARS
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

    from ema_env.sb3 import make_sb3_vec_env
    from train.rl.callbacks import COMMON_SEED_BASE, CommonEpisodesCallback
    from train.rl.wrappers import CommonEpisodes

    class Record(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.starts = []

        def reset(self):
            obs = self.venv.reset()
            self.starts.append(obs[0].copy())
            return obs

        def step_wait(self):
            return self.venv.step_wait()

    kw = dict(episode_steps=20, initial_state="random")
    record = Record(make_sb3_vec_env(n_envs=1, seed=3, **kw))
    crn = CommonEpisodes(record)
    model = ARS("LinearPolicy", VecMonitor(crn), n_delta=2, n_top=1, seed=0, device="cpu")
    model.learn(2 * 4 * 20, callback=CommonEpisodesCallback(crn, seed=7))
    starts = record.starts[1:]  # the first: SB3's reset before learning
    assert len(starts) == 8
    for it in range(2):
        seed = COMMON_SEED_BASE * 8 + it * 4 * 20
        obs0, _ = gym.make(ENV_ID, **kw).reset(seed=seed)
        for s in starts[4 * it: 4 * it + 4]:
            np.testing.assert_array_equal(s, obs0)
    assert not np.array_equal(starts[0], starts[4])


def _ars_candidate_returns(cls, n_envs: int, weights, n_eval_episodes: int, **kw):
    """Returns and timesteps of one ``evaluate_candidates`` call of ``cls`` on common episodes
    (iteration seed 4242), normalisation frozen so that both orders of evaluation see it alike."""
    from collections import deque

    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize

    from ema_env.sb3 import make_sb3_vec_env
    from train.rl.wrappers import CommonEpisodes

    class Nothing(BaseCallback):
        def _on_step(self):
            return True

    class EndFar(VecEnvWrapper):  # an episode also ends where |θ_l| > 1 rad: early ends, policy-dependent
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rew, dones, infos = self.venv.step_wait()
            return obs, rew, dones | (np.abs(obs[:, 3]) > 1.0), infos

    crn = CommonEpisodes(make_sb3_vec_env(n_envs=n_envs, seed=0, **kw), shared_rows=n_envs > 1)
    env = VecNormalize(VecMonitor(EndFar(crn)), norm_obs=True, norm_reward=False, training=False)
    env.obs_rms.var[:] = 4.0  # a normalisation that is not the identity
    model = cls("LinearPolicy", env, n_delta=len(weights) // 2, n_top=1, seed=0, device="cpu",
                n_eval_episodes=n_eval_episodes, policy_kwargs=dict(with_bias=True))
    model.ep_success_buffer = deque(maxlen=100)  # as ARS.learn's setup
    callback = Nothing()
    callback.init_callback(model)
    crn.use_seed(4242)
    returns = model.evaluate_candidates(weights, callback, None)
    return returns.numpy(), model.num_timesteps, [e["l"] for e in model.ep_info_buffer]


def test_batched_ars_candidates_in_rows_are_sb3_contribs_sequential_candidates():
    """BatchedARS (one candidate per row of a 6-row env) against sb3-contrib's ARS (candidates one
    after the other on one env), the same candidate weights on the same common episodes, two
    episodes per candidate, some ending early (a wrapper ends them where |θ_l| > 1): the same returns (float32),
    episode lengths and timesteps."""
    import torch
    from sb3_contrib import ARS

    from train.rl.batched_ars import BatchedARS

    kw = dict(episode_steps=60, initial_state="random", init_kwargs={"d": 15.0}, action_limit=10.0)
    n_params = 7 + 1  # LinearPolicy with bias on the 7 observations (preview_steps 0)
    weights = torch.randn(6, n_params, generator=torch.Generator().manual_seed(1))
    weights[:2] *= 40.0  # aggressive candidates: they leave |θ_l| ≤ 1 rad, their episodes end early
    seq, t_seq, len_seq = _ars_candidate_returns(ARS, 1, weights, 2, **kw)
    rows, t_rows, len_rows = _ars_candidate_returns(BatchedARS, 6, weights, 2, **kw)
    assert min(len_seq) < 60  # some episodes did end early
    assert len_rows == len_seq and t_rows == t_seq == sum(len_seq)
    np.testing.assert_allclose(rows, seq, rtol=2e-6)
    with pytest.raises(ValueError, match="n_envs must be 1"):
        _ars_candidate_returns(BatchedARS, 4, weights, 1, **kw)


def test_ars_n_envs_must_match_its_candidates(tmp_path):
    code, _, err = run_in_process("train", "--algo", "ars", "-n", "10", "-o", str(tmp_path / "r"), "--n-envs", "6",
                                  "--hyperparams", "n_delta:4")
    assert code == 2 and "n_envs must be 1" in err and "2 × n_delta = 8" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


class _LinearQuadratic(gym.Env):
    """``x' = A x + B a``, reward ``−(xᵀQx + aᵀRa)``, ``x_0 ~ N(0, I)``, 50 steps: a discounted
    LQR whose answer scipy's DARE gives."""

    A = np.array([[1.0, 0.1], [-0.2, 0.95]])
    B = np.array([[0.0], [0.1]])
    Q = np.diag([1.0, 0.5])
    R = np.array([[0.1]])

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = gym.spaces.Box(-1e3, 1e3, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.k = self.np_random.normal(size=2), 0
        return self.x.copy(), {}

    def step(self, a):
        a = np.asarray(a, dtype=np.float64)
        cost = self.x @ self.Q @ self.x + a @ self.R @ a
        self.x, self.k = self.A @ self.x + self.B @ a, self.k + 1
        return self.x.copy(), -float(cost), False, self.k >= 50, {}


def test_lspi_is_policy_iteration_to_the_discounted_lqr_gain():
    """On a linear plant with quadratic cost, LSTD-Q policy iteration from a = 0 reaches the
    discounted LQR gain of scipy's DARE (Hewer's algorithm with a learnt Q-function)."""
    from scipy.linalg import solve_discrete_are
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.rl.lspi import LSPI

    g = 0.95
    lq = _LinearQuadratic
    P = solve_discrete_are(np.sqrt(g) * lq.A, np.sqrt(g) * lq.B, lq.Q, lq.R)
    K = np.linalg.solve(lq.R + g * lq.B.T @ P @ lq.B, g * lq.B.T @ P @ lq.A)
    env = DummyVecEnv([_LinearQuadratic] * 4)
    model = LSPI("LinearPolicy", env, gamma=g, n_steps=50, exploration_std=0.5, ridge=0.0, seed=0)
    model.learn(8 * 4 * 50)
    lin = model.policy.action_net[0]
    W, b = lin.weight.detach().numpy().astype(float), lin.bias.detach().numpy().astype(float)
    np.testing.assert_allclose(W, -K, rtol=1e-6)  # 2e-8 here: quadratic convergence, float32 weights
    assert abs(b[0]) < 1e-6 * np.abs(K).max()
    with pytest.raises(ValueError, match="gamma must be a number in"):
        LSPI("LinearPolicy", env, gamma=1.0)


def test_lspi_trains_and_loads(tmp_path):
    """``--algo lspi`` through the trainer: an affine policy; load_agent's held-out costs are
    those of single-env rollouts of the loaded agent; the numpy actor is the agent."""
    from train.rl.agents import load_agent

    out = tmp_path / "lspi"
    _train("lspi", out, 4 * 3 * 40, "n_envs:4", "n_steps:40", "buffer_size:1000", eval_freq=160)
    agent = load_agent(out)
    assert agent.algo == "lspi"
    lin = agent.model.policy.action_net[0]
    assert lin.bias is not None and tuple(lin.weight.shape) == (1, 7)
    _held_out_costs_and_numpy_actor_are_the_agents(out, agent)
