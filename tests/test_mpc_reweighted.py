"""The MPC's ``"reweighted"`` terminal (:mod:`controllers.reweighted`): its LQ pass against a
stacked least-squares solve built here, its value without the heat's price against the exact LQT
(:mod:`controllers.exact`, other kernels), and the MPC with it against the certified optimum
(Clarabel) where the plant-LQ terminal puts corrections off."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from rollout import closed_loop, env_rollout

import ema_env  # noqa: F401
from controllers import _kernels
from controllers.env_access import episode_reference
from controllers.exact import exact_design
from controllers.mpc import REWEIGHTED_HORIZON, MPCController
from controllers.optimal import simulate_inputs, solve_optimal
from controllers.reweighted import ReweightedTail
from ema_env.config import make_config


def _stacked_solve(A, B, Qx, qx, R, M, P_N, v_N, x0):
    """``min_U J`` of :func:`controllers._kernels.reweighted_pass`'s problem with the states
    eliminated (``x_j = Φ_j x0 + Γ_j U``): the normal equations of the quadratic in ``U``."""
    n, m = M.shape[0], A.shape[0]
    Phi, Gam = np.empty((n + 1, m)), np.zeros((n + 1, m, n))
    Phi[0] = x0
    for j in range(n):
        Phi[j + 1] = A @ Phi[j]
        Gam[j + 1] = A @ Gam[j]
        Gam[j + 1, :, j] += B
    H = np.zeros((n, n))
    g = np.zeros(n)
    c = 0.0

    def add(W, lin, X0, Xg):  # wᵀWw − 2 linᵀw with w = X0 + Xg U
        nonlocal H, g, c
        H += Xg.T @ W @ Xg
        g += Xg.T @ (W @ X0 - lin)
        c += X0 @ W @ X0 - 2 * lin @ X0

    for j in range(n):
        E = np.zeros((n,))
        E[j] = 1.0
        W = M[j].copy()
        W[:m, :m] += Qx
        W[m, m] += R
        add(W, np.r_[qx[j], 0.0], np.r_[Phi[j], 0.0], np.vstack([Gam[j], E[None, :]]))
    add(P_N, v_N, Phi[n], Gam[n])
    U = np.linalg.solve(H, -g)
    return U, float(U @ H @ U + 2 * g @ U + c)


def test_reweighted_pass_equals_the_stacked_least_squares_solve():
    """The kernel's plan and value (``V_0(x0) = x0ᵀP_0x0 − 2v_0ᵀx0``, up to the problem's
    constant) on the EMA's plant with random positive semidefinite stage weights."""
    cfg = make_config(thermal_model="abs")
    A = np.ascontiguousarray(cfg.model.A[:5, :5])
    B = np.ascontiguousarray(cfg.model.B[:5, 0])
    rng = np.random.default_rng(3)
    n = 12
    L = rng.normal(size=(n, 6, 3))
    M = np.ascontiguousarray(np.einsum("jak,jbk->jab", L, L))
    Qx = np.zeros((5, 5))
    Qx[3, 3] = 4000.0
    qx = np.ascontiguousarray(rng.normal(size=(n, 5)))
    Pn = rng.normal(size=(5, 2))
    P_N, v_N, R = Pn @ Pn.T, rng.normal(size=5), 1.0
    values = []
    for x0 in (rng.normal(size=5), rng.normal(size=5)):
        Ps, vs, XU = np.empty((n + 1, 5, 5)), np.empty((n + 1, 5)), np.empty((n, 6))
        _kernels.reweighted_pass(A, B, Qx, qx, R, M, P_N, v_N, np.ascontiguousarray(x0), Ps, vs, XU)
        U, J = _stacked_solve(A, B, Qx, qx, R, M, P_N, v_N, x0)
        np.testing.assert_allclose(XU[:, 5], U, rtol=1e-7, atol=1e-9 * np.max(np.abs(U)))
        values.append((x0 @ Ps[0] @ x0 - 2 * vs[0] @ x0, J))
    (V_a, J_a), (V_b, J_b) = values
    assert (V_a - V_b) == pytest.approx(J_a - J_b, rel=1e-7, abs=1e-9 * max(abs(J_a), abs(J_b)))


def test_reweighted_tail_without_a_heat_price_is_the_exact_lqt():
    """``Q_life = 0`` and ``Q1 = 0``: no weight on the current, so the tail is the tracker of the
    plant; its value differences equal those of the exact LQT (riccati_gains and feedforward),
    whose ``d`` does not enter the cost there."""
    cfg = make_config(thermal_model="abs", episode_steps=200, reference="sine", Q1=0.0, terminal_cost=True)
    r = 0.5 * np.sin(np.linspace(0.0, 6.0, cfg.episode_steps + 1))
    lqt = exact_design(cfg.model, cfg.weights, r)
    tail = ReweightedTail(cfg).solve(r, np.zeros(6), 0)
    rng = np.random.default_rng(0)
    za, zb = np.r_[rng.normal(size=5) * 0.1, 0.0], np.r_[rng.normal(size=5) * 0.1, 0.0]
    V = [z[:5] @ tail.P[0] @ z[:5] - 2 * tail.v[0] @ z[:5] for z in (za, zb)]
    W = [float(lqt.cost_to_go(z)) for z in (za, zb)]
    assert V[0] - V[1] == pytest.approx(W[0] - W[1], rel=1e-6)


ABS_800 = dict(thermal_model="abs", episode_steps=800, initial_state="random", terminal_cost=True, Q1=0.0)


@pytest.mark.parametrize("reference, seed, q_life", [
    ({"reference": "random_steps"}, 900003, 1e7),
    ({"reference": "sine", "reference_kwargs": {"amplitude": 0.611, "period": 16.1645}}, 900015, 1e7),
])
def test_reweighted_mpc_near_the_certified_optimum_where_the_plant_lq_terminal_is_not(reference, seed, q_life):
    """Held-out-like episodes (800 steps) with the ageing dominating the cost: the default MPC
    (``"reweighted"``, one-step window) is within 2 % of the certified optimum and above its
    lower bound; the plant-LQ terminal of a 50-step window prices the currents after the window at
    no ageing and puts the corrections off, at least 10 % above the optimum."""
    kw = {**ABS_800, **reference, "Q_life": q_life}
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=seed)
    cfg, r, z0 = env.unwrapped.config, episode_reference(env, 0), env.unwrapped.state.copy()
    opt = solve_optimal(cfg, reference=r, z0=z0)
    ctl = MPCController(cfg)
    assert (ctl.terminal, ctl.horizon) == ("reweighted", REWEIGHTED_HORIZON)
    J, U = closed_loop(ctl, cfg, r, z0)
    assert np.all(np.abs(U) <= cfg.action_limit)
    assert opt.lower_bound <= J <= 1.02 * opt.upper_bound
    J_lq, _ = closed_loop(MPCController(cfg, terminal="dare_plant", horizon=50), cfg, r, z0)
    assert J_lq > 1.10 * opt.upper_bound
    # the tail's own plan (no input bound) costs, on the env's accounting, within 5 % of J* as well
    plan = ReweightedTail(cfg).solve(r, z0, 0).plan  # the tail the MPC solves at the episode's start
    assert np.all(np.abs(plan[:, 5]) <= cfg.action_limit)  # (the tail does not impose the bound)
    J_plan, _, _ = simulate_inputs(cfg, plan[:, 5], r, z0)
    assert opt.lower_bound <= J_plan <= 1.05 * opt.upper_bound


def test_one_step_window_does_not_apply_a_bound_its_multiplier_releases():
    """A 400-step episode from a random state where, at step 1, the one-step window's active set
    releases the input bound its limit of times: the step must not be applied as "nearly settled"
    (it was, at the bound, and the episode cost 1.14 × J*). Against the certified optimum."""
    env = gym.make("EMADegradation-v0", **{**ABS_800, "episode_steps": 400, "reference": "random_steps", "Q_life": 1e6})
    env.reset(seed=900003)
    cfg, r, z0 = env.unwrapped.config, episode_reference(env, 0), env.unwrapped.state.copy()
    opt = solve_optimal(cfg, reference=r, z0=z0)
    J, _ = closed_loop(MPCController(cfg), cfg, r, z0)
    assert opt.lower_bound <= J <= 1.02 * opt.upper_bound


def test_reweighted_terminal_refuses_a_linear_model_and_bad_settings():
    lin = make_config(thermal_model="linear", Q_life=1e3)
    with pytest.raises(ValueError, match="terminal='reweighted' needs the 'abs' thermal model"):
        MPCController(lin, terminal="reweighted")
    with pytest.raises(ValueError, match="terminal='reweighted' needs the 'abs' thermal model"):
        MPCController(make_config(thermal_model="abs", Q_life=1e3), terminal="reweighted", thermal_model="linear")
    with pytest.raises(ValueError, match="needs thermal_model='abs'"):
        ReweightedTail(lin)
    cfg = make_config(thermal_model="abs", Q_life=1e3)
    for kw, name in (({"floor": 0.0}, "floor"), ({"floor": np.nan}, "floor"), ({"iterations": -1}, "iterations"),
                     ({"iterations": 1.5}, "iterations")):
        with pytest.raises(ValueError, match=name):
            ReweightedTail(cfg, **kw)
    assert MPCController(lin, thermal_model="linear").terminal == "tail"  # auto on the linear model: unchanged
    assert MPCController(lin).terminal == "dare"  # the abs plan of the linear model: unchanged
    assert MPCController(make_config(thermal_model="abs")).terminal == "dare"  # no ageing: unchanged


def test_mpc_with_a_life_budget_meets_it_near_the_budget_optimum():
    """``life_budget=B`` on an env without the ageing in its cost (``J`` is the cost the budget form
    minimises): the episode's ageing, as the env counts it, is within ``B``, and ``J`` within 1 %
    of the certified budget optimum (:func:`controllers.solve_optimal` with ``life_budget``) and
    above its lower bound; ``B`` is 0.8 × the ageing of the same MPC without a budget."""
    kw = {**ABS_800, "reference": "sine", "reference_kwargs": {"amplitude": 0.611, "period": 16.1645}, "Q_life": 0.0}
    _, free, _ = env_rollout(kw, 900015)
    B = 0.8 * free
    J, age, pol = env_rollout(kw, 900015, life_budget=B, budget_period=300)
    assert pol.controller.terminal == "reweighted"
    assert len(pol.controller.budget_prices()) == 3  # k = 0, 300, 600
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=900015)
    opt = solve_optimal(env, life_budget=B)
    assert age <= B
    assert opt.lower_bound <= J <= 1.01 * opt.upper_bound


def test_life_budget_refuses_what_it_cannot_plan():
    abs_cfg = make_config(thermal_model="abs")
    for kw, match in (({"life_budget": np.nan}, "life_budget must be"), ({"life_budget": True}, "life_budget must be"),
                      ({"life_budget": 1.0, "terminal": "dare"}, "life_budget needs"),
                      ({"life_budget": 1.0, "thermal_model": "linear"}, "life_budget needs"),
                      ({"life_budget": 1.0, "budget_period": 0}, "budget_period")):
        with pytest.raises(ValueError, match=match):
            MPCController(abs_cfg, **kw)
    with pytest.raises(ValueError, match="life_budget needs"):
        MPCController(make_config(thermal_model="linear"), life_budget=1.0)
    # a hot winding ages without any current: a budget below that is refused at the episode's start
    cfg = make_config(thermal_model="abs", episode_steps=200, reference="sine", Q1=0.0)
    z0 = np.zeros(6)
    z0[5] = 10.0
    m = cfg.model
    floor = m.dt * np.sum(2.0 ** (10.0 * m.A4[0, 0] ** np.arange(1, 201) / 10.0) - 1.0)  # Montsinger, by hand
    r = np.zeros(201)
    ctl = MPCController(cfg, life_budget=0.999 * floor)
    ctl.reset(r)
    with pytest.raises(ValueError, match=f"life_budget=.* is infeasible.* at least {floor:.6g} s"):
        ctl.control(0, z0)
    ctl = MPCController(cfg, life_budget=1.001 * floor)
    ctl.reset(r)
    assert abs(ctl.control(0, z0)) <= cfg.action_limit


def test_budget_prices_are_kept_per_row_and_episode():
    """Two rows with budgets set at different steps keep their own lists (each starting at
    ``k = 0``), a new episode starts them afresh, and a row that does not exist is refused."""
    cfg = make_config(**{**ABS_800, "episode_steps": 60, "Q_life": 0.0})
    ctl = MPCController(cfg, life_budget=1.0, budget_period=20)
    refs = np.vstack([np.full(61, 0.5), np.full(61, -0.3)])
    Z = np.zeros((2, 6))
    for _episode in range(2):
        ctl.reset(refs)
        for k in range(30):
            U = ctl.control(k, Z)
            Z = np.array([cfg.model.step(Z[i], float(U[i])) for i in range(2)])
        for i in range(2):
            assert [p[0] for p in ctl.budget_prices(i)] == [0, 20]
    with pytest.raises(ValueError, match="row index"):
        ctl.budget_prices(2)


@pytest.mark.parametrize("bad", [np.zeros((59, 6)), np.zeros((60, 5)), np.full((60, 6), np.nan)])
def test_reweighted_start_validated(bad):
    cfg = make_config(**{**ABS_800, "episode_steps": 60, "Q_life": 1e5})
    with pytest.raises(ValueError, match="start must be"):
        ReweightedTail(cfg).solve(np.zeros(61), np.zeros(6), 0, start=bad)
