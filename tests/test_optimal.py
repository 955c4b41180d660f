"""The certified finite-horizon optimum (:mod:`controllers.optimal`) against things it did not
compute itself: the exact LQT's value function, an independent least-squares solution of the
whole problem (condensed, ``numpy.linalg.lstsq`` / ``scipy.optimize.lsq_linear`` with input
bounds), the environment's own step-by-step accounting of other input sequences, and a
continuous-time ``scipy.integrate.solve_ivp`` rollout of eq. (43) with ``|i_m|``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import paper_model as pm
import pytest
import scipy.optimize
from rollout import episode_cost
from scipy.integrate import solve_ivp

import ema_env  # noqa: F401
from controllers import LQTPolicy, exact_design
from controllers.optimal import OptimalControlError, simulate_inputs, solve_optimal
from ema_env.config import make_config
from ema_env.model import abs_quadrature

TIGHT = {"tol_gap_rel": 1e-12, "tol_gap_abs": 1e-12, "tol_feas": 1e-12, "iterative_refinement_enable": True}


def _reference(N, seed=1):
    rng = np.random.default_rng(seed)
    n1 = N // 3
    return np.concatenate([np.zeros(5), np.ones(n1), rng.uniform(-1, 1, N + 1 - 5 - n1)])


def condensed_lsq(model, Q, R, Q1, r, z0, terminal, S_N=None, P_N=None):
    """J(u) = ‖M u − c‖² for the linear model, states by stacking z_{k+1} = A z_k + B u_k;
    Δd_k from successive states (as the env accounts it), Δd_N = A3 x_N + (A4 − 1) d_N."""
    A, B = model.A, model.B[:, 0]
    N = r.size - 1
    S_N = Q if S_N is None else S_N
    P_N = Q1 if P_N is None else P_N
    free = [np.array(z0, dtype=float)]
    Gam = [np.zeros((6, N))]
    for k in range(N):
        free.append(A @ free[-1])
        G = A @ Gam[-1]
        G[:, k] += B
        Gam.append(G)
    terms = []  # (row of M, entry of c): one squared residual each
    for k in range(N):
        e = np.zeros(N)
        e[k] = np.sqrt(R)
        terms += [
            (np.sqrt(Q) * Gam[k][3], np.sqrt(Q) * (r[k] - free[k][3])),
            (e, 0.0),
            (np.sqrt(Q1) * (Gam[k + 1][5] - Gam[k][5]), -np.sqrt(Q1) * (free[k + 1][5] - free[k][5])),
        ]
    if terminal:
        E = np.concatenate([model.A3[0], [model.A4[0, 0] - 1.0]])
        terms += [
            (np.sqrt(S_N) * Gam[N][3], np.sqrt(S_N) * (r[N] - free[N][3])),
            (np.sqrt(P_N) * (E @ Gam[N]), -np.sqrt(P_N) * (E @ free[N])),
        ]
    return np.array([t[0] for t in terms]), np.array([t[1] for t in terms])


# ----------------------------------------------------------------------------- linear model
@pytest.mark.parametrize("Q1", [1e2, 1e8])
@pytest.mark.parametrize("terminal", [True, False])
def test_linear_model_equals_exact_lqt_and_least_squares(Q1, terminal):
    N = 60
    r = _reference(N)
    z0 = np.array([0.2, 0.3, -0.5, 0.3, -0.5, 0.05])
    cfg = make_config(thermal_model="linear", episode_steps=N, reference=r, Q1=Q1, terminal_cost=terminal)
    res = solve_optimal(cfg, r, z0)
    M, c = condensed_lsq(cfg.model, 4000.0, 1.0, Q1, r, z0, terminal)
    u_ls, *_ = np.linalg.lstsq(M, c, rcond=None)
    J_ls = float(np.sum((M @ u_ls - c) ** 2))
    assert np.abs(u_ls).max() < cfg.action_limit  # the bound is inactive: the LQT is the optimum
    assert res.lower_bound == pytest.approx(J_ls, rel=1e-6)
    assert res.upper_bound == pytest.approx(J_ls, rel=1e-6)
    assert res.lower_bound <= res.upper_bound * (1 + 1e-12)
    np.testing.assert_allclose(res.u, u_ls, rtol=1e-4, atol=1e-6 * np.abs(u_ls).max())
    if terminal:  # the exact LQT's value function includes the terminal term
        J_lqt = exact_design(cfg.model, cfg.weights, r).cost_to_go(z0)
        assert res.lower_bound == pytest.approx(J_lqt, rel=1e-6)


def test_linear_model_with_active_input_bounds_equals_bounded_least_squares():
    N = 50
    r = np.concatenate([np.zeros(3), np.ones(N - 2)])
    z0 = np.zeros(6)
    lim = 0.6
    cfg = make_config(thermal_model="linear", episode_steps=N, reference=r, Q1=1e8, terminal_cost=True,
                      action_limit=lim)
    res = solve_optimal(cfg, r, z0, solver_settings=TIGHT)
    M, c = condensed_lsq(cfg.model, 4000.0, 1.0, 1e8, r, z0, True)
    ls = scipy.optimize.lsq_linear(M, c, bounds=(-lim, lim), tol=1e-14, lsmr_tol="auto", max_iter=5000)
    J_ls = float(np.sum((M @ ls.x - c) ** 2))
    assert np.max(np.abs(res.u)) <= lim
    assert np.sum(np.isclose(np.abs(res.u), lim, rtol=1e-6)) >= 3  # active
    assert res.lower_bound == pytest.approx(J_ls, rel=1e-6)
    assert res.upper_bound == pytest.approx(J_ls, rel=1e-6)
    # and the unbounded LQT is not feasible here: its cost is lower than the bounded optimum
    assert exact_design(cfg.model, cfg.weights, r).cost_to_go(z0) < res.lower_bound * (1 - 1e-3)


# ----------------------------------------------------------------------------- abs model
def _env_cost_of_actions(env, actions, seed):
    env.reset(seed=seed)
    J = 0.0
    for a in actions:
        _, rew, term, trunc, _ = env.step(np.array([a], dtype=np.float32))
        assert not term
        J -= rew
    assert trunc
    return J


def test_abs_lower_bound_below_every_feasible_input_sequence():
    N = 120
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=1e8, observation_dtype=np.float64)
    env.reset(seed=7)
    res = solve_optimal(env)
    assert res.gap <= 1e-3
    assert res.lower_bound <= res.upper_bound
    # the env's own return of the plan (float32 actions: rounding ~1e-7 of u)
    J_plan_env = _env_cost_of_actions(env, res.u / env.unwrapped.action_limit, 7)
    assert J_plan_env == pytest.approx(res.upper_bound, rel=1e-5)
    # the exact LQT (optimal on the linear model) run in the abs env
    pol = LQTPolicy(env, method="exact")
    obs, _ = env.reset(seed=7)
    J_lqt, start = 0.0, True
    for _ in range(N):
        a, _ = pol.predict(obs, episode_start=np.array([start]))
        start = False
        obs, rew, _, _, _ = env.step(a)
        J_lqt -= rew
    assert res.lower_bound <= J_lqt
    # random input sequences around the plan and from scratch
    rng = np.random.default_rng(0)
    a_plan = res.u / env.unwrapped.action_limit
    for scale in (1e-4, 1e-3, 1e-2):
        J = _env_cost_of_actions(env, a_plan + scale * rng.normal(size=N), 7)
        assert res.lower_bound <= J
    for _ in range(3):
        J = _env_cost_of_actions(env, rng.uniform(-0.05, 0.05, size=N), 7)
        assert res.lower_bound <= J


def test_abs_lower_bound_nondecreasing_with_nested_groupings_and_exact_at_800():
    N = 30
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=_reference(N, 3), Q1=1e8)
    r = _reference(N, 3)
    z0 = np.array([0.0, 0.4, 0.5, 0.4, 0.5, 0.1])
    lbs, ubs = [], []
    for P in (1, 4, 16, 80, 800):
        res = solve_optimal(cfg, r, z0, panels=P, gap_tol=1e9, solver_settings=TIGHT)  # no refinement
        assert res.n_groups == P * N
        lbs.append(res.lower_bound)
        ubs.append(res.upper_bound)
    assert all(b >= a * (1 - 1e-10) for a, b in zip(lbs, lbs[1:]))
    assert lbs[-1] > lbs[0] * (1 + 1e-4)  # the grouping matters on this episode
    assert all(lb <= min(ubs) * (1 + 1e-10) for lb in lbs)
    # with one node per group the relaxation is the env's model (heat costs: d0 > 0, T0 > 0)
    assert (ubs[-1] - lbs[-1]) / lbs[-1] < 1e-8


@pytest.mark.parametrize("name", ["heldout_sine_00", "heldout_sine_01", "heldout_sine_03", "heldout_square_02"])
def test_held_out_episodes_at_q1_1e5_are_certified_through_the_solver_ladder(name):
    """Held-out episodes of the abs model at Q1 = 1e5 on which the fast solver settings fail
    (Clarabel InsufficientProgress on sine_01, and with Clarabel 0.11.1 on square_02 with each of
    the first four settings; a gap of 1.5e-3 and 2.0e-3 with nothing left to refine on sine_00 and
    sine_03): with SOLVER_LADDER they are certified to gap_tol, the upper
    bound is the env's own cost of the plan's inputs, and the lower bound is below the env's cost
    of the exact LQT and of the MPC on the same episode."""
    from controllers import MPCPolicy
    from controllers.optimal import SOLVER_LADDER
    from train.evaluation.optimum import episode_start
    from train.evaluation.scenarios import select_scenarios

    scen = {s.name: s for s in select_scenarios("heldout", None, None)}[name]
    kw = {**scen.env_kwargs, "Q1": 1e5, "thermal_model": "abs", "observation_dtype": np.float64}
    cfg = make_config(**kw)
    r, z0 = episode_start(cfg, scen.seed)
    res = solve_optimal(cfg, r, z0)
    assert res.gap <= 1e-3
    assert all(0 <= h["solver_rung"] < len(SOLVER_LADDER) for h in res.history)
    env = gym.make("EMADegradation-v0", **kw)
    actions = res.u / cfg.action_limit
    assert _env_cost_of_actions(env, actions, scen.seed) == pytest.approx(res.upper_bound, rel=1e-9)
    for pol in (LQTPolicy(env, "exact"), MPCPolicy(env)):
        assert res.lower_bound <= episode_cost(env, pol, scen.seed)


def test_uniform_panels_are_doubled_until_the_gap_is_met():
    N = 40
    r = _reference(N, 3)
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=r, Q1=1e8)
    z0 = np.array([0.0, 0.4, 0.5, 0.4, 0.5, 0.1])
    first = solve_optimal(cfg, r, z0, panels=1, gap_tol=1e9)
    tol = 0.3 * first.gap  # not met by one group per sample
    res = solve_optimal(cfg, r, z0, panels=1, gap_tol=tol)
    groups = [h["n_groups"] for h in res.history]
    assert len(groups) >= 2 and groups == [N * 2**i for i in range(len(groups))]
    assert res.gap <= tol and res.panels == 2 ** (len(groups) - 1)
    assert res.lower_bound >= first.lower_bound * (1 - 1e-10)


def test_abs_no_sign_change_within_samples_gives_lb_equal_ub():
    """A stiff load (K_l = 10) held at a 1-rad steady state needs ~10 A of one sign: the optimum
    never reverses the current, so one group per sample is exact (LB = UB)."""
    N = 100
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=np.ones(N + 1), Q1=1e2, K_l=10.0)
    m = cfg.model
    M = np.zeros((6, 6))
    M[:5, :5] = m.A1 - np.eye(5)
    M[:5, 5] = m.B1[:, 0]
    M[5, 3] = 1.0
    x_ss = np.linalg.solve(M, np.r_[np.zeros(5), 1.0])[:5]
    res = solve_optimal(cfg, np.ones(N + 1), np.r_[x_ss, 0.2], panels=1, gap_tol=1e9, solver_settings=TIGHT)
    _, ix, iu, _ = abs_quadrature(m.params, m.dt, m.abs_panels, m.abs_nodes)
    currents = res.z[:-1, :5] @ ix + res.u[:, None] * iu
    assert currents.min() > 1.0  # the construction: no sign change anywhere
    assert (res.upper_bound - res.lower_bound) / res.lower_bound < 1e-9


def test_abs_plan_cost_matches_solve_ivp_rollout_of_eq43():
    """The plan's inputs held over each sample, eq. (40)-(43) with |i_m| integrated by solve_ivp:
    its cost agrees with the env's accounting (upper_bound) to the env quadrature's accuracy."""
    N = 12
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=_reference(N, 5), Q1=1e8, terminal_cost=True)
    r = _reference(N, 5)
    z0 = np.array([-3.0, 0.2, 0.0, 0.2, 0.0, 0.0])
    res = solve_optimal(cfg, r, z0)
    p = pm.params()
    z = z0.copy()
    J, currents = 0.0, []
    for k in range(N):
        sol = solve_ivp(pm.rhs(p, float(res.u[k]), "abs"), (0.0, pm.TS), z, method="DOP853", rtol=1e-10,
                        atol=1e-12, max_step=pm.TS / 1000)
        assert sol.success
        zn = sol.y[:, -1]
        currents.append(sol.y[0])
        J += pm.utility_track(z, zn, float(res.u[k]), r[k], 4000.0, 1.0, 1e8)
        z = zn
    dN = float(cfg.model.A3[0] @ z[:5] + (cfg.model.A4[0, 0] - 1.0) * z[5])
    J += 4000.0 * (z[3] - r[N]) ** 2 + 1e8 * dN**2
    cur = np.concatenate(currents)
    assert cur.min() < -0.1 and cur.max() > 0.1  # |i| ≠ i on this run
    assert J == pytest.approx(res.upper_bound, rel=1e-4)
    np.testing.assert_allclose(res.z[-1, 5], z[5], rtol=1e-4)
    assert res.lower_bound <= res.upper_bound


def test_abs_input_bounds_respected_and_active():
    N = 80
    lim = 0.5
    r = np.concatenate([np.zeros(2), np.ones(N - 1)])
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=r, Q1=1e8, action_limit=lim, terminal_cost=True)
    res = solve_optimal(cfg, r, np.zeros(6))
    assert np.max(np.abs(res.u)) <= lim
    assert np.sum(np.abs(res.u) >= lim * (1 - 1e-6)) >= 3
    assert res.gap <= 1e-3
    # the env clips at the same bound: its return for the normalised plan is the upper bound
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, reference=r, Q1=1e8,
                   action_limit=lim, terminal_cost=True, observation_dtype=np.float64)
    assert _env_cost_of_actions(env, res.u / lim, 0) == pytest.approx(res.upper_bound, rel=1e-5)


@pytest.mark.parametrize("thermal", ["linear", "abs"])
def test_regulate_task(thermal):
    N = 60
    env = gym.make("EMADegradation-v0", task="regulate", thermal_model=thermal, episode_steps=N,
                   terminal_cost=True, observation_dtype=np.float64)
    env.reset(seed=3)
    z0 = env.unwrapped.state
    assert np.any(z0[:5] != 0)
    res = solve_optimal(env)
    J_lqr_linear = exact_design(env.unwrapped.model, env.unwrapped.weights, np.zeros(N + 1)).cost_to_go(z0)
    if thermal == "linear":
        assert res.lower_bound == pytest.approx(J_lqr_linear, rel=1e-6)
    else:
        pol = LQTPolicy(env, method="exact")
        obs, _ = env.reset(seed=3)
        J, start = 0.0, True
        for _ in range(N):
            a, _ = pol.predict(obs, episode_start=np.array([start]))
            start = False
            obs, rew, _, _, _ = env.step(a)
            J -= rew
        assert res.lower_bound <= J
        assert res.gap <= 1e-3
    # the cost the result reports is the env's accounting of its plan
    J_sim, _, _ = simulate_inputs(env.unwrapped.config, res.u, np.zeros(N + 1), z0)
    assert J_sim == pytest.approx(res.upper_bound, rel=1e-12)


def test_env_and_config_sources_agree():
    N = 40
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, Q1=1e8, observation_dtype=np.float64)
    env.reset(seed=11)
    a = solve_optimal(env)
    cfg = env.unwrapped.config
    b = solve_optimal(cfg, env.unwrapped.reference_trajectory, env.unwrapped.state)
    assert a.lower_bound == pytest.approx(b.lower_bound, rel=1e-12)
    np.testing.assert_array_equal(a.u, b.u)


# ----------------------------------------------------------------------------- bad input
def test_bad_arguments_name_the_argument():
    N = 20
    cfg = make_config(thermal_model="abs", episode_steps=N)
    r = np.ones(N + 1)
    z0 = np.zeros(6)
    cases = [
        (dict(config_or_env=object()), "config_or_env"),
        (dict(config_or_env=cfg, z0=z0), "reference"),
        (dict(config_or_env=cfg, reference=r), "z0"),
        (dict(config_or_env=cfg, reference=r[:N], z0=z0), "reference"),
        (dict(config_or_env=cfg, reference=np.full(N + 1, np.nan), z0=z0), "reference"),
        (dict(config_or_env=cfg, reference=r, z0=np.zeros(5)), "z0"),
        (dict(config_or_env=cfg, reference=r, z0=z0, panels=0), "panels"),
        (dict(config_or_env=cfg, reference=r, z0=z0, panels=801), "panels"),
        (dict(config_or_env=cfg, reference=r, z0=z0, panels=True), "panels"),
        (dict(config_or_env=cfg, reference=r, z0=z0, gap_tol=0.0), "gap_tol"),
        (dict(config_or_env=cfg, reference=r, z0=z0, gap_tol=float("nan")), "gap_tol"),
        (dict(config_or_env=cfg, reference=r, z0=z0, max_solves=0), "max_solves"),
        (dict(config_or_env=cfg, reference=r, z0=z0, solver_settings={"no_such_setting": 1}), "no_such_setting"),
    ]
    for kwargs, name in cases:
        with pytest.raises(ValueError, match=name):
            solve_optimal(**kwargs)
    reg = make_config(task="regulate", episode_steps=N)
    with pytest.raises(ValueError, match="reference"):
        solve_optimal(reg, reference=r, z0=z0)
    env = gym.make("EMADegradation-v0", episode_steps=N)
    with pytest.raises(ValueError, match="reset"):
        solve_optimal(env)
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    with pytest.raises(ValueError, match="z0"):
        solve_optimal(env)


def test_solver_failure_and_unreachable_gap_raise_optimal_control_error():
    N = 30
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=_reference(N), Q1=1e8)
    r, z0 = _reference(N), np.array([0.0, 0.4, 0.5, 0.4, 0.5, 0.0])
    with pytest.raises(OptimalControlError, match="status"):
        solve_optimal(cfg, r, z0, solver_settings={"max_iter": 2})
    with pytest.raises(OptimalControlError, match="gap") as err:
        solve_optimal(cfg, r, z0, panels=1, gap_tol=1e-12, max_solves=1)
    assert err.value.result is not None and err.value.result.gap > 1e-12


def test_abs_history_records_the_presplit():
    """The adaptive grouping's pre-split from the exact LQT's plan is recorded with the first solve
    (its statistics used to be dropped before they reached ``history``)."""
    from train.evaluation.optimum import episode_start

    cfg = make_config(thermal_model="abs", terminal_cost=True, episode_steps=600)
    r, z0 = episode_start(cfg, 3)
    first = solve_optimal(cfg, r, z0).history[0]
    assert first["presplit_groups"] >= 0 and first["presplit_time"] > 0.0
