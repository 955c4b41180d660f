"""The Q1-conditioned LSPI agent (``--algo lspi_q1``): its gain schedule against hand-computed
interpolation weights, each node's policy against scipy's discounted DARE for that node's cost,
and the trained agent through the trainer and ``load_agent``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from test_baselines import _held_out_costs_and_numpy_actor_are_the_agents, _LinearQuadratic, _train

from train.rl.gain_schedule import ScheduledLinearPolicy, check_nodes, schedule_weights, scheduled_action


def test_schedule_weights_are_hat_functions():
    nodes = np.array([2.0, 3.0, 5.0])
    w = schedule_weights(np.array([1.0, 2.0, 2.5, 3.0, 4.5, 5.0, 7.0]), nodes)
    expected = [[1, 0, 0], [1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0.25, 0.75], [0, 0, 1], [0, 0, 1]]
    np.testing.assert_allclose(w, expected, atol=1e-15)
    np.testing.assert_array_equal(schedule_weights(np.array([-3.0, 9.0]), np.array([4.0])), [[1.0], [1.0]])
    for bad in ([], [3.0, 3.0], [5.0, 2.0], "2,3", [2.0, float("nan")]):
        with pytest.raises(ValueError, match="q1_nodes"):
            check_nodes(bad)


def test_scheduled_policy_is_each_nodes_affine_law_and_interpolates_between():
    """At ``q = q_i`` the action is ``W_i x + b_i``; half-way between two nodes their mean; held
    outside the nodes; clipped to [-1, 1]; torch and numpy paths agree; saved gains reload."""
    obs_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    pol = ScheduledLinearPolicy(obs_space, act_space, q1_nodes=[2.0, 8.0])
    W = np.array([[[0.1, -0.2, 0.05]], [[-0.3, 0.1, 0.2]]])
    b = np.array([[0.01], [-0.02]])
    pol.set_gains(W, b)
    x = np.array([[0.5, -1.0, 2.0], [1.0, 0.3, -0.4]])
    for q, expect in ((2.0, x @ W[0].T + b[0]), (8.0, x @ W[1].T + b[1]), (1.0, x @ W[0].T + b[0]),
                      (12.0, x @ W[1].T + b[1]), (5.0, 0.5 * (x @ W[0].T + b[0] + x @ W[1].T + b[1])),
                      (3.5, 0.75 * (x @ W[0].T + b[0]) + 0.25 * (x @ W[1].T + b[1]))):
        obs = np.hstack([x, np.full((2, 1), q)])
        with th.no_grad():
            got = pol(th.as_tensor(obs)).numpy()
        np.testing.assert_allclose(got, expect, rtol=1e-12)
        np.testing.assert_allclose(scheduled_action(obs, np.array([2.0, 8.0]), W, b), expect, rtol=1e-12)
    big = np.array([[100.0, 0.0, 0.0, 2.0], [-100.0, 0.0, 0.0, 2.0]])
    np.testing.assert_array_equal(scheduled_action(big, np.array([2.0, 8.0]), W, b), [[1.0], [-1.0]])
    clone = ScheduledLinearPolicy(**pol._get_constructor_parameters())
    clone.load_state_dict(pol.state_dict())
    np.testing.assert_array_equal(clone.gains()[1], W)
    with pytest.raises(ValueError, match="log10 Q1"):
        ScheduledLinearPolicy(gym.spaces.Box(-1, 1, (1,)), act_space, q1_nodes=[2.0])


class _LinearQuadraticQ1(_LinearQuadratic):
    """test_baselines' plant with a ``Q1`` drawn per episode (log-uniform in [1, 100]) shown as the
    last observation entry ``log10 Q1``; stage cost ``xᵀQx + aᵀRa + Q1 (cᵀx)²`` reported in the
    env's terms (``tracking_cost``, ``input_cost``, ``delta_d = cᵀx``): at each ``Q1`` a discounted
    LQR with state weight ``Q + Q1 c cᵀ``."""

    c = np.array([0.3, -0.2])
    keys = ("tracking_cost", "input_cost", "delta_d")

    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        self.q = self.np_random.uniform(0.0, 2.0)
        return np.append(obs, self.q), info

    def step(self, a):
        a = np.asarray(a, dtype=np.float64)
        info = {"tracking_cost": float(self.x @ self.Q @ self.x), "input_cost": float(a @ self.R @ a),
                "delta_d": float(self.c @ self.x)}
        cost = info["tracking_cost"] + info["input_cost"] + 10.0 ** self.q * info["delta_d"] ** 2
        info = {k: v for k, v in info.items() if k in self.keys}
        self.x, self.k = self.A @ self.x + self.B @ a, self.k + 1
        return np.append(self.x, self.q), -cost, False, self.k >= 50, info


def test_each_node_reaches_the_discounted_lqr_gain_of_its_q1():
    """With every transition's cost relabelled to each node, node ``i`` converges to scipy's
    discounted LQR gain for the state weight ``Q + Q1_i c cᵀ`` — though the data were collected at
    other ``Q1`` (drawn per episode) by the scheduled policy."""
    from scipy.linalg import solve_discrete_are
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.rl.scheduled_lspi import ScheduledLSPI

    g, lq, nodes = 0.95, _LinearQuadraticQ1, [0.0, 1.0, 2.0]
    env = DummyVecEnv([_LinearQuadraticQ1] * 4)
    model = ScheduledLSPI("ScheduledLinearPolicy", env, q1_nodes=nodes, gamma=g, n_steps=50,
                          exploration_std=0.5, ridge=0.0, seed=0)
    model.learn(8 * 4 * 50)
    _, W, b = model.policy.gains()
    for i, q in enumerate(nodes):
        Qi = lq.Q + 10.0 ** q * np.outer(lq.c, lq.c)
        P = solve_discrete_are(np.sqrt(g) * lq.A, np.sqrt(g) * lq.B, Qi, lq.R)
        K = np.linalg.solve(lq.R + g * lq.B.T @ P @ lq.B, g * lq.B.T @ P @ lq.A)
        np.testing.assert_allclose(W[i], -K, rtol=1e-6)
        assert abs(b[i, 0]) < 1e-6 * np.abs(K).max()
    assert not np.allclose(W[0], W[2], rtol=0.05)  # the nodes did learn different laws


def test_a_node_whose_fit_is_not_convex_restarts_from_its_nearest_convex_neighbour(monkeypatch):
    """Fits given by hand (H_aa < 0 at nodes 0 and 3): node 0 takes node 1's new law (the nearest
    convex one), node 3 node 2's (equally near 2 and 4: the lower); convex nodes get
    ``−H_aa⁻¹ H_ax / s``."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.rl.scheduled_lspi import ScheduledLSPI

    model = ScheduledLSPI("ScheduledLinearPolicy", DummyVecEnv([_LinearQuadraticQ1]), q1_nodes=[0, 1, 2, 3, 4])
    model.obs_scale = np.array([2.0, 4.0, 1.0])  # x / s: s = (2, 4); the last entry is log10 Q1
    hs = []
    for i, haa in enumerate([-1.0, 2.0, 4.0, -3.0, 8.0]):
        H = np.zeros((4, 4))  # z = [x1/s1, x2/s2, a, 1]
        H[2, 2] = haa
        H[2, :2] = H[:2, 2] = [i + 1.0, -1.0]
        H[2, 3] = H[3, 2] = 0.5 * i
        hs.append(H)
    monkeypatch.setattr(model, "_lstdq_nodes", lambda W, b: hs)
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, []))
    assert model._improve() is False
    _, W, b = model.policy.gains()
    law = {i: (-np.array([i + 1.0, -1.0]) / hs[i][2, 2] / [2.0, 4.0], -0.5 * i / hs[i][2, 2]) for i in (1, 2, 4)}
    for node, source in ((0, 1), (1, 1), (2, 2), (3, 2), (4, 4)):
        np.testing.assert_allclose(W[node, 0], law[source][0], rtol=1e-15)
        assert b[node, 0] == pytest.approx(law[source][1], rel=1e-15)


def test_an_env_without_the_cost_terms_is_refused():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.rl.scheduled_lspi import ScheduledLSPI

    class NoDelta(_LinearQuadraticQ1):
        keys = ("tracking_cost", "input_cost")

    model = ScheduledLSPI("ScheduledLinearPolicy", DummyVecEnv([NoDelta]), q1_nodes=[0.0, 2.0], n_steps=5)
    with pytest.raises(ValueError, match="'delta_d'"):
        model.learn(5)


def test_lspi_q1_trains_and_loads(tmp_path):
    """``--algo lspi_q1`` through the trainer: load_agent's held-out costs (each episode at its
    own drawn Q1) are single-env rollouts of the loaded agent; the numpy actor is the agent."""
    from train.rl.agents import load_agent

    out = tmp_path / "lspi_q1"
    _train("lspi_q1", out, 4 * 3 * 40, "n_envs:4", "n_steps:40", "buffer_size:1000", "q1_nodes:[2.0,8.0]",
           env=("q1_range:(1e2,1e10)",), eval_freq=160)
    agent = load_agent(out)
    assert agent.algo == "lspi_q1" and agent.model.policy.q1_nodes == [2.0, 8.0]
    _held_out_costs_and_numpy_actor_are_the_agents(out, agent, q1_range=(1e2, 1e10))
    from train.rl.fast_actor import numpy_actor

    assert numpy_actor(agent).__name__ == "fast"  # the numpy schedule, not agent.predict


def test_lspi_q1_needs_q1_range(tmp_path, run_cli):
    for env in ("q1_range:None", "terminal_cost:True"):
        code, _, err = run_cli("train", "--algo", "lspi_q1", "-n", "10", "-o", str(tmp_path / "r"), "--env-kwargs", env)
        assert code == 2 and "lspi_q1 needs q1_range" in err, err
        assert len(err.strip().splitlines()) == 1
    code, _, err = run_cli("train", "--algo", "lspi_q1", "-n", "10", "-o", str(tmp_path / "r"), "--hyperparams",
                           "q1_nodes:[3.0,2.0]")
    assert code == 2 and "q1_nodes must be strictly increasing" in err, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("ema-degradation train: error:"), err
    assert not (tmp_path / "r").exists()


def test_zero_lspi_residual_over_the_degradation_blind_base_is_that_tracker(tmp_path, monkeypatch):
    """``--algo residual_lspi --hyperparams base:classical`` with a zero residual: its episode is,
    bit for bit, the causal LQT's on a scenario whose cost has ``Q1 = 0`` (the design the
    evaluation makes for that scenario), and not the degradation-aware causal LQT's."""
    # both sides through the same (Python) stepping of the law: the identity checked here is the
    # residual's; the compiled loop is checked against the Python one in test_rollout_compiled
    monkeypatch.setenv("EMA_COMPILED_ROLLOUTS", "0")
    from train.evaluation import Scenario, evaluate, make_policies
    from train.evaluation.policies import PolicyEntry
    from train.rl.agents import load_agent

    out = tmp_path / "rl"
    _train("residual_lspi", out, 2 * 40, "n_envs:2", "n_steps:40", "base:classical", env=("preview_steps:5",))
    agent = load_agent(out)
    assert agent.residual == ("classical", 1.0, None)
    with th.no_grad():
        for p in agent.model.policy.parameters():
            p.zero_()
    kw = dict(episode_steps=300, initial_state="random", reference="random_steps", preview_steps=5)
    res = evaluate([Scenario("s", "t", kw, 7)], [PolicyEntry("residual", "agent", agent)],
                   keep_trajectories=["s"], optimum=False)["trajectories"]["s"]["residual"]
    blind = evaluate([Scenario("s", "t", {**kw, "Q1": 0.0}, 7)], make_policies(["causal"]),
                     keep_trajectories=["s"], optimum=False)["trajectories"]["s"]["causal"]
    aware = evaluate([Scenario("s", "t", kw, 7)], make_policies(["causal"]),
                     keep_trajectories=["s"], optimum=False)["trajectories"]["s"]["causal"]
    np.testing.assert_array_equal(res.U, blind.U)
    np.testing.assert_array_equal(res.Z, blind.Z)
    assert np.abs(res.U - aware.U).max() > 1e-3  # the degradation-aware tracker acts otherwise


def test_report_shows_a_residual_agents_base_controller(tmp_path):
    """``report`` puts a residual agent's base beside it (the agent with its residual zeroed):
    over the causal LQT that row is the causal LQT with the agent's window, evaluated apart, on
    the scenarios at the training ``Q1`` (1e8); at the other ``Q1`` of Fig. 2 the base stays the
    one the agent was trained with (designed at 1e8), where ``causal_preview5`` is re-designed."""
    from train.report import report

    out = tmp_path / "rl"
    _train("residual_lspi", out, 2 * 40, "n_envs:2", "n_steps:40", env=("preview_steps:5",))
    rep = report([out], suite_name="quick", horizon=60, progress=False)["by_thermal_model"]["linear"]
    base, causal = rep["analytic"]["base_causal_preview5"], rep["analytic"]["causal_preview5"]
    assert set(base) == set(causal) >= {"heldout", "fig2_q1=1e8", "fig2_q1=1e2"}
    for scenario in ("heldout", "fig2_q1=1e8"):
        assert base[scenario]["J"] == pytest.approx(causal[scenario]["J"], rel=1e-12)
    assert base["fig2_q1=1e2"]["J"] > 1.5 * causal["fig2_q1=1e2"]["J"]  # a design for 1e8, run at 1e2
    agent = rep["agents"]["residual_lspi[base=causal]"]
    assert any(agent[s]["J_ratio"]["values"][0] != base[s]["J_ratio"] for s in base)  # it did learn something


def test_report_runs_the_causal_reference_with_the_agents_bound(tmp_path):
    """``causal_preview<H>`` has the agent's interface: its window and its ±10 rad (as in lspi.yml),
    not the scenario's ±50 rad, and its ``J / J*`` is to the same ``J*`` as the agent's. At
    ``Q1 = 1e2`` on Fig. 2 the causal LQT commands more than 10 rad, so the bound shows."""
    from train.evaluation import evaluate, make_policies, select_scenarios
    from train.report import report

    out = tmp_path / "rl"
    _train("residual_lspi", out, 2 * 40, "n_envs:2", "n_steps:40", env=("preview_steps:5", "action_limit:10.0"))
    rep = report([out], suite_name="fig2", horizon=60, progress=False)["by_thermal_model"]["linear"]
    row = rep["analytic"]["causal_preview5"]["fig2_q1=1e2"]
    scen = select_scenarios("fig2", None, 60)
    own = {r["scenario"]: r for r in evaluate(scen, make_policies(["exact", "causal"]),
                                              env_overrides={"preview_steps": 5, "action_limit": 10.0})["rows"]
           if r["policy"] == "causal"}
    wide = {r["scenario"]: r for r in evaluate(scen, make_policies(["exact", "causal"]),
                                               env_overrides={"preview_steps": 5})["rows"]
            if r["policy"] == "causal"}
    assert row["J"] == pytest.approx(own["fig2_q1=1e2"]["J"], rel=1e-12)
    assert row["J"] > 1.01 * wide["fig2_q1=1e2"]["J"]  # ±10 rad costs more than ±50 rad there
    # J / J* with the scenario's J* (its ±50 rad optimum), the agent's denominator
    assert row["J_ratio"] == pytest.approx(row["J"] / wide["fig2_q1=1e2"]["J_star"], rel=1e-12)
    assert wide["fig2_q1=1e2"]["J_star"] < 0.99 * own["fig2_q1=1e2"]["J_star"]  # (the ±10 rad J* is not it)
