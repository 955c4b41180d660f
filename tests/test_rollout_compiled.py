"""The rollout engine's compiled path: rows of affine policies run in one compiled episode loop.

``simulate(..., compiled=False)`` steps every row in the Python loop (one batched env step per
sample, the law applied by ``FeedbackLaw.control``); the default runs the analytic rows through
``ema_env.batched.run_affine``. The two must give the same episodes, including rows that end early
while others go on, and mixed with controllers that stay in Python. Independently, one episode of
the exact LQT is checked against ``gym.make`` stepped by ``LQTPolicy.predict``.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from controllers import LQTPolicy
from controllers.env_access import episode_reference
from ema_env.config import make_config
from train.evaluation.policies import ANALYTIC, AnalyticRows, design_policies, make_policies
from train.evaluation.rollout import COMPILED_ENV, simulate

NAMES = list(ANALYTIC)
FIELDS = ("Z", "U", "r", "tracking", "input", "degradation", "delta_d")


def _same(a, b, rtol=1e-12, j_rtol=1e-12):
    """Two episodes equal to ``rtol`` (relative to each array's largest entry; J to ``j_rtol``), same end."""
    assert (a.steps, a.terminated, a.reason, a.seed) == (b.steps, b.terminated, b.reason, b.seed)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * max(np.abs(y).max(), 1.0), err_msg=name)
    for name in ("terminal_tracking", "terminal_degradation"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=j_rtol, abs=j_rtol * abs(b.J))
    assert a.J == pytest.approx(b.J, rel=j_rtol)


class Constant:
    """A controller that stays in the Python loop: a constant normalised action on its rows."""

    needs_env_observation = True
    full_information = False

    def __init__(self, rows: int, action: float) -> None:
        self.rows, self.action, self.calls = rows, action, 0

    def start(self, references):
        assert len(references) == self.rows

    def act(self, k, obs64, obs):
        self.calls += 1
        return np.full(self.rows, self.action)


def _analytic(config):
    pols, failed = design_policies(make_policies(NAMES), config)
    assert not failed
    return pols


@pytest.mark.parametrize("thermal", ["linear", "abs"])
def test_compiled_rows_equal_the_python_loop_with_terminations(thermal):
    """Every analytic policy, a winding-failure threshold that ends some episodes early (not all),
    a terminal cost on those that reach N, and a Python controller's rows between two analytic blocks."""
    # a low Q1 (heat is cheap) and a low failure threshold: some episodes end early, not all
    fail, d0 = {"linear": (0.08, 0.05), "abs": (0.3, 0.1)}[thermal]
    cfg = make_config(thermal_model=thermal, Q1=1.0, episode_steps=600, terminal_cost=True, preview_steps=3,
                      failure_temperature=fail, initial_state="random", init_kwargs={"theta": 0.5, "d": d0})
    pols = _analytic(cfg)
    seeds = list(range(11, 11 + 2 * len(pols) + 2))

    def run(compiled):
        ctl = [AnalyticRows(pols, cfg), Constant(2, 0.4), AnalyticRows(pols[::-1], cfg)]
        return simulate(cfg, seeds, ctl, compiled=compiled), ctl[1].calls

    slow, calls_slow = run(False)
    fast, calls_fast = run(True)
    assert calls_fast > 0 and calls_slow > 0  # (the Python loop runs until its own rows have ended)
    for a, b in zip(fast, slow):
        _same(a, b)
    ended = [e.reason for e in slow if e.terminated]
    assert "winding_failure" in ended and len(ended) < len(slow)  # the case is exercised
    assert any(e.terminal_tracking > 0 for e in slow)


def test_full_information_rows_on_an_output_env():
    """On an env that shows y the LQG rows stay in Python (an estimator); the full-information
    reference rows act on the state and are compiled: both as in the Python loop."""
    cfg = make_config(observation="output", episode_steps=400, terminal_cost=True)
    pols = _analytic(cfg)
    ref = LQTPolicy(cfg, estimator="kalman")

    def run(compiled):
        ctl = [AnalyticRows(pols, cfg), AnalyticRows([ref], cfg, full_information=True)]
        assert [c.compilable for c in ctl] == [False, True]
        return simulate(cfg, 3, ctl, compiled=compiled)

    for a, b in zip(run(True), run(False)):
        _same(a, b)


def test_environment_variable_forces_the_python_loop(monkeypatch):
    """``EMA_COMPILED_ROLLOUTS=0``: compilable rows are stepped by ``act`` in the Python loop."""
    cfg = make_config(episode_steps=50)
    calls = []

    class Counted(AnalyticRows):
        def act(self, k, obs64, obs):
            calls.append(k)
            return super().act(k, obs64, obs)

    fast = simulate(cfg, 1, [Counted(_analytic(cfg), cfg)])
    assert calls == []
    monkeypatch.setenv(COMPILED_ENV, "0")
    slow = simulate(cfg, 1, [Counted(_analytic(cfg), cfg)])
    assert calls == list(range(50))
    for a, b in zip(fast, slow):
        _same(a, b)


def _env_episode(kw, seed, action):
    """J and states of ``gym.make`` stepped by ``action(policy, k, obs)`` (policy: the exact LQT of the env)."""
    env = gym.make("EMADegradation-v0", **kw)
    policy = LQTPolicy(env, method="exact")
    obs, _ = env.reset(seed=seed)
    J, Z, done, k = 0.0, [env.unwrapped.state], False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(action(env, policy, k, obs))
        J -= reward
        Z.append(info["state"])
        done, k = terminated or truncated, k + 1
    return J, np.array(Z)


def _predict(env, policy, k, obs):
    return policy.predict(obs)[0]


LAWS: dict = {}


def _law64(env, policy, k, obs):
    """The same policy's law with float64 actions (``predict`` rounds them to float32)."""
    if k == 0:
        LAWS[id(env)] = policy.law([episode_reference(env)])
    u = LAWS[id(env)].control(k, obs[None].astype(np.float64))
    return np.clip(u / policy.config.action_limit, -1.0, 1.0)


@pytest.mark.parametrize(("thermal", "action"), [("linear", _predict), ("linear", _law64), ("abs", _law64)])
def test_compiled_exact_lqt_equals_the_env(thermal, action):
    """One exact-LQT episode of ``simulate`` against ``gym.make`` stepped by ``LQTPolicy.predict``
    (float32 actions; on the linear model the episode is the optimum, flat in u: J to 1e-10), and
    by the policy's law with float64 actions, as the engine passes them (J to 1e-10 on both models)."""
    kw = {"thermal_model": thermal, "episode_steps": 1500, "terminal_cost": True, "observation_dtype": np.float64}
    J, Z = _env_episode(kw, 8, action)
    cfg = make_config(**kw)
    ep = simulate(cfg, 8, [AnalyticRows([LQTPolicy(cfg, method="exact")], cfg)])[0]
    assert ep.steps == 1500 and not ep.terminated
    assert abs(ep.J - J) <= 1e-10 * abs(J)
    np.testing.assert_allclose(ep.Z, Z, rtol=0, atol=(1e-6 if action is _predict else 1e-10) * np.abs(Z).max())


PRETRAINED = Path(__file__).resolve().parents[1] / "train" / "pretrained"


@pytest.mark.parametrize("name", ["lspi", "lspi_q1"])
def test_trained_linear_agents_compiled_equal_their_numpy_actor(name):
    """LSPI and LSPI scheduled on Q1 (linear actors on the raw observation) run in the compiled loop
    and give the numpy actor's episodes (J to 1e-12; the trajectories to 1e-9: the dot products sum
    in another order)."""
    from train.evaluation.protocol import agent_config
    from train.rl.agents import load_agent

    agent = load_agent(PRETRAINED / name)
    cfg = agent_config(agent, {"Q1": 1e5, "episode_steps": 2000, "terminal_cost": True}, None, {})
    rows = agent.rows(cfg, 2)
    assert rows.compilable_network
    fast = simulate(cfg, [4, 5], [rows])
    slow = simulate(cfg, [4, 5], [agent.rows(cfg, 2)], compiled=False)
    for a, b in zip(fast, slow):
        _same(a, b, rtol=1e-9, j_rtol=1e-12)
        assert a.steps == 2000


@pytest.mark.parametrize("name", ["ars", "sac", "td3", "ppo"])
def test_network_agents_compiled_equal_the_env_stepped_by_their_sb3_model(name):
    """ARS (a normalised observation) and the MLP actors of SAC, TD3 and PPO run in the compiled
    loop (:func:`ema_env.batched.run_network_policy`). Their episodes equal ``gym.make`` stepped
    one step at a time by the agent's ``predict`` (SB3's torch model): J to 1e-6, the states to
    1e-5 of their scale (float32 network arithmetic in another order)."""
    from train.evaluation.protocol import agent_config
    from train.rl.agents import load_agent

    agent = load_agent(PRETRAINED / name)
    cfg = agent_config(agent, {"Q1": 1e5, "episode_steps": 2000, "terminal_cost": True}, None, {})
    rows = agent.rows(cfg, 2)
    assert rows.compilable_network
    for ep, seed in zip(simulate(cfg, [4, 5], [rows]), [4, 5]):
        env = gym.make("EMADegradation-v0", **cfg.kwargs)
        obs, _ = env.reset(seed=seed)
        J, Z, done, first = 0.0, [env.unwrapped.state], False, True
        while not done:
            action, _ = agent.predict(obs, episode_start=np.array([first]))
            first = False
            obs, reward, terminated, truncated, info = env.step(action)
            J -= reward
            Z.append(info["state"])
            done = terminated or truncated
        Z = np.array(Z)
        assert ep.steps == len(Z) - 1 == 2000
        assert abs(ep.J - J) <= 1e-6 * abs(J)
        assert np.abs(ep.Z - Z).max() <= 1e-5 * np.abs(Z).max()


@pytest.mark.parametrize("name", ["sac", "ppo"])
def test_compiled_network_episode_replays_through_the_numpy_actor_and_the_env(name):
    """Each action of a compiled MLP episode is the numpy actor's (SB3's layers copied to numpy, its
    products by BLAS) on the observation of the recorded state, to 1e-12; and the env, reset with the same seed and
    stepped by those inputs, gives the recorded states (to 1e-12 of their scale: ``u / limit ·
    limit`` rounds) and J (to 1e-12)."""
    from train.evaluation.protocol import agent_config
    from train.rl.agents import load_agent
    from train.rl.fast_actor import numpy_actor

    agent = load_agent(PRETRAINED / name)
    cfg = agent_config(agent, {"Q1": 1e5, "episode_steps": 600, "terminal_cost": True,
                               "observation_dtype": np.float64}, None, {})
    rows = agent.rows(cfg, 1)
    assert rows.compilable_network
    ep = simulate(cfg, [7], [rows])[0]
    act = numpy_actor(agent)
    env = gym.make("EMADegradation-v0", **cfg.kwargs)
    obs, _ = env.reset(seed=7)
    limit = cfg.action_limit
    J, scale = 0.0, np.abs(ep.Z).max()
    for k in range(ep.steps):
        np.testing.assert_allclose(env.unwrapped.state, ep.Z[k], rtol=0, atol=1e-12 * scale)
        o = np.array(obs, dtype=np.float64)
        o[:6] = ep.Z[k]  # the recorded state (the env's differs by the rounding of u / limit · limit)
        a = float(np.clip(act(o[None])[0, 0], -1.0, 1.0))
        assert ep.U[k] == pytest.approx(a * limit, rel=1e-12, abs=1e-12 * limit)
        obs, reward, terminated, truncated, info = env.step(np.array([ep.U[k] / limit]))
        J -= reward
    np.testing.assert_allclose(env.unwrapped.state, ep.Z[-1], rtol=0, atol=1e-12 * scale)
    assert J == pytest.approx(ep.J, rel=1e-12)


def test_run_network_policy_equals_numpy_layers_and_refuses_bad_layers():
    """A hand-made two-layer network (tanh, then relu and a clip) in the compiled loop against the same
    network in numpy stepping :class:`ema_env.batched.BatchedEMA` one sample at a time (states to
    1e-12), two weight sets on three rows; bad layers are refused by name."""
    from ema_env.batched import BatchedEMA, run_network_policy

    cfg = make_config(episode_steps=400, Q1=1e5, terminal_cost=True)
    rng = np.random.default_rng(3)
    fast, slow = BatchedEMA(cfg, 3), BatchedEMA(cfg, 3)
    for core in (fast, slow):
        for i in range(3):
            core.seed(i, 20 + i)
            core.reset_env(i)
    D = fast.observe().shape[1]
    W1, b1 = rng.normal(size=(2, 8, D)) * 0.3, rng.normal(size=(2, 8)) * 0.1
    W2, b2 = rng.normal(size=(2, 1, 8)), rng.normal(size=(2, 1)) * 0.1
    sets = np.array([1, 0, 1])
    mean, std = rng.normal(size=D) * 0.01, 0.5 + rng.uniform(size=D)
    out = run_network_policy(fast, [(W1, b1, "tanh"), (W2, b2, "relu")], gain_rows=sets, mean=mean, std=std,
                             clip_obs=5.0, post="clip", low=-0.5, high=0.7)
    Z = [slow.z.copy()]
    for _ in range(cfg.episode_steps):
        x = np.clip((slow.observe64().astype(np.float32).astype(np.float64) - mean) / std, -5.0, 5.0)
        h = np.tanh(np.einsum("nod,nd->no", W1[sets], x) + b1[sets])
        y = np.maximum(np.einsum("nod,nd->no", W2[sets], h) + b2[sets], 0.0)[:, 0]
        slow.step(np.clip(y, -0.5, 0.7))
        Z.append(slow.z.copy())
    Z = np.array(Z)
    np.testing.assert_allclose(out.Z, Z, rtol=0, atol=1e-12 * np.abs(Z).max())
    for layers, match in [([(W1, b1, "sigmoid"), (W2, b2, "none")], "activation"),
                          ([(W1[:, :, :-1], b1, "tanh"), (W2, b2, "none")], r"layers\[0\]: W"),
                          ([(W1, b1, "tanh")], "one output"),
                          ([(W1, b1[:1], "tanh"), (W2, b2, "none")], r"layers\[0\]: b"),
                          ([], "at least one")]:
        core = BatchedEMA(cfg, 3)
        for i in range(3):
            core.reset_env(i)
        with pytest.raises(ValueError, match=match):
            run_network_policy(core, layers, gain_rows=sets)
