"""The MPC's Riccati active-set solver (:mod:`controllers.mpc`, ``solver="riccati"``) against
solves that share none of its code: the horizon QP rebuilt from the env's own cost accounting
(:func:`controllers.optimal.simulate_inputs`) and solved by Clarabel plus an exact KKT solve on
Clarabel's active set; the certified optimum of :mod:`controllers.optimal`; the OSQP path."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from rollout import closed_loop

import ema_env  # noqa: F401
from controllers.mpc import MPCController, horizon_for
from controllers.optimal import simulate_inputs, solve_optimal
from ema_env.config import make_config

TIGHT_CLARABEL = {"tol_gap_rel": 1e-12, "tol_gap_abs": 1e-12, "tol_feas": 1e-12, "iterative_refinement_enable": True}


def dense_qp(cfg, r, z0):
    """``J(u) = uᵀHu + 2gᵀu + c`` of the whole episode (linear model: exactly quadratic) from the
    env's accounting at 1 + 2N + N(N−1)/2 input sequences."""
    N = cfg.episode_steps
    J = lambda u: simulate_inputs(cfg, u, r, z0)[0]  # noqa: E731
    c = J(np.zeros(N))
    e = np.eye(N)
    Jp = np.array([J(e[i]) for i in range(N)])
    Jm = np.array([J(-e[i]) for i in range(N)])
    H = np.diag(0.5 * (Jp + Jm) - c)
    for i in range(N):
        for j in range(i + 1, N):
            H[i, j] = H[j, i] = 0.5 * (J(e[i] + e[j]) - Jp[i] - Jp[j] + c)
    g = 0.25 * (Jp - Jm)
    return H, g, c


def box_qp_exact(H, g, lim):
    """min uᵀHu + 2gᵀu, |u| ≤ lim: Clarabel for the active set, then the KKT system on it."""
    import clarabel
    import scipy.sparse as sp

    n = g.size
    st = clarabel.DefaultSettings()
    st.verbose = False
    for k, v in TIGHT_CLARABEL.items():
        setattr(st, k, v)
    A = sp.vstack([sp.eye(n), -sp.eye(n)]).tocsc()
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(2 * H)).tocsc(), 2 * g, A, np.full(2 * n, lim),
                                 [clarabel.NonnegativeConeT(2 * n)], st).solve()
    u = np.array(sol.x)
    act = np.where(u > lim * (1 - 1e-6), 1, np.where(u < -lim * (1 - 1e-6), -1, 0))
    free = act == 0
    ue = act * lim * 1.0
    ue[free] = np.linalg.solve(H[np.ix_(free, free)], -(g[free] + H[np.ix_(free, ~free)] @ ue[~free]))
    return ue, act


@pytest.mark.parametrize("lim", [0.3, 100.0])
def test_linear_plan_equals_exact_box_qp_and_satisfies_kkt(lim):
    """The whole episode as one horizon (H = N, the env's terminal term): the plan is the
    box-constrained QP's solution to 1e-8, with and without active bounds."""
    N = 24
    rng = np.random.default_rng(7)
    r = np.r_[np.zeros(4), np.ones(10), -0.6 * np.ones(N - 13)]
    cfg = make_config(thermal_model="linear", episode_steps=N, reference=r, Q1=1e8, terminal_cost=True,
                      action_limit=lim)
    n_active = 0
    for trial in range(4):
        z0 = np.zeros(6) if trial == 0 else np.r_[rng.normal(0, 0.3, 5), rng.uniform(0, 0.05)]
        H, g, _ = dense_qp(cfg, r, z0)
        ctl = MPCController(cfg, horizon=N, thermal_model="linear")
        ctl.reset(r)
        ctl.control(0, z0)
        u = ctl.last_plan()
        assert ctl.stats()["osqp_fallback_steps"] == 0
        ue, act = box_qp_exact(H, g, lim)
        n_active += int(np.sum(act != 0))
        np.testing.assert_allclose(u, ue, rtol=0, atol=1e-8 * max(1.0, np.abs(ue).max()))
        # KKT of the convex box QP at the controller's plan
        grad = 2 * (H @ u + g)
        scale = np.abs(2 * g).max()
        assert np.all(np.abs(u) <= lim * (1 + 1e-12))
        free = np.abs(u) < lim * (1 - 1e-9)
        assert np.all(np.abs(grad[free]) <= 1e-7 * scale)
        assert np.all(grad[u >= lim * (1 - 1e-9)] <= 1e-7 * scale)
        assert np.all(grad[u <= -lim * (1 - 1e-9)] >= -1e-7 * scale)
    if lim < 1:
        assert n_active >= 4  # the bounds were active
    else:
        assert n_active == 0


def test_abs_plan_equals_the_relaxed_qp_optimum():
    """The abs plan (6 node groups per sample) at the steps whose horizon reaches the episode's
    end (so the horizon QP is the rest of the episode with the env's terminal term) equals the
    certified optimum of the same relaxation from that state (Clarabel, uniform groups, one
    solve), on a closed loop whose current reverses (signs and kinks of the active set in use).
    Steps handed to OSQP (the active set did not settle) are skipped; most must settle."""
    N, H = 60, 20
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=1e8, reference="sine", observation_dtype=np.float64)
    env.reset(seed=11)
    cfg = env.unwrapped.config
    r, z = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state.copy()
    ctl = MPCController(cfg, horizon=H, panels=6)
    ctl.reset(r)
    compared, signs = 0, set()
    for k in range(N):
        fb = ctl.stats().get("osqp_fallback_steps", 0)
        u = ctl.control(k, z)
        if k >= N - H and ctl.stats()["osqp_fallback_steps"] == fb:
            rest = make_config(thermal_model="abs", episode_steps=N - k, reference=r[k:], Q1=1e8, terminal_cost=True)
            opt = solve_optimal(rest, r[k:], z, panels=6, gap_tol=1e9, solver_settings=TIGHT_CLARABEL)
            plan = ctl.last_plan()
            np.testing.assert_allclose(plan, opt.u, rtol=0, atol=1e-6 * np.abs(opt.u).max())
            signs |= set(np.unique(ctl._rows[0].sig).tolist())  # the groups' planned signs (0: kink)
            compared += 1
        z = cfg.model.step(z, u)
    assert compared >= H // 2
    assert {-1.0, 1.0} <= signs  # the current reverses within the compared plans


def test_long_horizon_closed_loop_approaches_the_optimum_at_large_q1():
    """Linear model, Q1 = 1e10 (the slow thermal costate): the default horizon rule and the
    "tail" terminal bring the closed loop within 3 % of J* (the 50-step window with the plant-only
    DARE terminal costs ~1.3-1.9 × J* on such episodes)."""
    N = 1500
    env = gym.make("EMADegradation-v0", thermal_model="linear", episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=1e10, reference="random_steps", observation_dtype=np.float64)
    env.reset(seed=4321)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    opt = solve_optimal(env)
    ctl = MPCController(cfg, thermal_model="linear")
    assert ctl.horizon == horizon_for(1e10) == 200
    J, _ = closed_loop(ctl, cfg, r, z0)
    assert opt.lower_bound * (1 - 1e-12) <= J <= 1.03 * opt.upper_bound


def test_riccati_and_osqp_paths_agree_on_the_abs_model():
    """Same closed-loop cost by both solvers; most Riccati steps settle (else the comparison would
    be OSQP against itself)."""
    N = 200
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=1e8, observation_dtype=np.float64)
    env.reset(seed=900_012)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    Js = {}
    for solver in ("riccati", "osqp"):
        ctl = MPCController(cfg, horizon=30, solver=solver)
        Js[solver], _ = closed_loop(ctl, cfg, r, z0)
        if solver == "riccati":
            assert ctl.stats()["osqp_fallback_steps"] <= N // 4
    assert Js["riccati"] == pytest.approx(Js["osqp"], rel=2e-3)


def test_horizon_rule_and_bad_solver_arguments():
    assert [horizon_for(q) for q in (1e2, 1e8, 1e9, 1e10, 1e20)] == [50, 50, 100, 200, 1600]
    cfg = make_config(thermal_model="abs", episode_steps=20)
    with pytest.raises(ValueError, match="solver"):
        MPCController(cfg, solver="daqp")
    with pytest.raises(ValueError, match="tail"):
        MPCController(cfg, solver="osqp", terminal="tail")
    ctl = MPCController(cfg, horizon=5)
    with pytest.raises(RuntimeError, match="plan"):
        ctl.last_plan()


@pytest.mark.parametrize("q_life", [0.0, 0.1])
def test_abs_plan_settles_without_a_price_on_the_heat(q_life):
    """``Q1 = 0`` with no (or a tiny) ageing price: the sign of a node group's current does not
    matter to the cost, so every Riccati step settles without OSQP (it used to cycle between
    signs on most steps), and the closed loop costs the certified optimum."""
    N = 300
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=0.0, Q_life=q_life, reference="random_steps", observation_dtype=np.float64)
    env.reset(seed=1)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    opt = solve_optimal(env)
    ctl = MPCController(cfg)
    J, _ = closed_loop(ctl, cfg, r, z0)
    assert ctl.stats()["osqp_fallback_steps"] == 0
    assert opt.lower_bound * (1 - 1e-9) <= J <= 1.001 * opt.upper_bound


def test_nearly_settled_steps_are_not_handed_to_osqp(monkeypatch):
    """A held-out abs episode (``heldout_random_steps_00``): the steps whose active set cycles only
    in later stages with a cheap heat misstatement are solved by their last plan; OSQP then solves
    under 1 % of the steps (85 before), and the closed loop is that of the controller handing every
    unsettled step to OSQP to 1e-6."""
    import controllers.mpc as mpc

    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=3000, initial_state="random",
                   terminal_cost=True, reference="random_steps", observation_dtype=np.float64)
    env.reset(seed=900000)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    out = {}
    for tol in (mpc.UNSETTLED_TOL, 0.0):
        monkeypatch.setattr(mpc, "UNSETTLED_TOL", tol)
        ctl = MPCController(cfg)
        out[tol] = closed_loop(ctl, cfg, r, z0)[0], ctl.stats()["osqp_fallback_steps"]
    (J, fb), (J_osqp, fb_osqp) = out.values()
    assert fb < 0.01 * cfg.episode_steps < fb_osqp
    assert J == pytest.approx(J_osqp, rel=1e-6)
