"""The MPC with the env's insulation ageing term (``Q_life > 0``, :mod:`controllers.mpc`) against
solves that share none of its code: on the linear model the whole episode's optimum by Newton
steps with box-constrained QP subproblems (Clarabel) on prediction matrices built here, costed by
the env's own accounting (:func:`controllers.optimal.simulate_inputs`); on the abs model the
certified optimum and the MPC that ignores the term."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from rollout import env_rollout

import ema_env  # noqa: F401
from controllers.env_access import episode_reference
from controllers.mpc import MPCController
from controllers.optimal import simulate_inputs, solve_optimal
from ema_env.config import make_config


def _prediction(cfg, z0):
    """``Z_k = Φ_k + G_k u`` of the linear model, ``k = 0 … N``."""
    N = cfg.episode_steps
    A, B = np.asarray(cfg.model.A), np.asarray(cfg.model.B)[:, 0]
    Phi, G = np.empty((N + 1, 6)), np.zeros((N + 1, 6, N))
    Phi[0] = z0
    for k in range(N):
        Phi[k + 1] = A @ Phi[k]
        G[k + 1] = A @ G[k]
        G[k + 1, :, k] += B
    return Phi, G


def _box_qp(H, g, lo, hi):
    """min ½sᵀHs + gᵀs, lo ≤ s ≤ hi: Clarabel for the active set, then the KKT system on it."""
    import clarabel
    import scipy.sparse as sp

    n = g.size
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_rel = st.tol_gap_abs = st.tol_feas = 1e-12
    sc = np.max(np.abs(H))
    A = sp.vstack([sp.eye(n), -sp.eye(n)]).tocsc()
    s = np.array(clarabel.DefaultSolver(sp.triu(sp.csc_matrix(H / sc)).tocsc(), g / sc, A, np.r_[hi, -lo],
                                        [clarabel.NonnegativeConeT(2 * n)], st).solve().x)
    up, dn = s > hi - 1e-9 * (1 + np.abs(hi)), s < lo + 1e-9 * (1 + np.abs(lo))
    out = np.where(up, hi, np.where(dn, lo, s))
    free = ~(up | dn)
    if free.any():
        out[free] = np.linalg.solve(H[np.ix_(free, free)], -(g[free] + H[np.ix_(free, ~free)] @ out[~free]))
    return out


def linear_optimum_with_ageing(cfg, r, z0):
    """The inputs minimising the env's ``J`` (tracking, input, ``Q1`` heating rate, terminal term and
    ``Q_life · dt · expm1(c d_{k+1})``) of the linear model's whole episode, ``|u| ≤ action_limit``:
    the quadratic part assembled from the prediction matrices, then damped Newton steps."""
    w, m, N = cfg.weights, cfg.model, cfg.episode_steps
    o = m.output_index
    Phi, G = _prediction(cfg, z0)
    e = np.r_[np.asarray(m.A3)[0], float(m.A4[0, 0]) - 1.0]
    L = np.vstack([G[:N, o, :], G[1:, 5, :] - G[:N, 5, :], (e @ G[N])[None], G[N, o][None]])
    off = np.concatenate([Phi[:N, o] - r[:N], Phi[1:, 5] - Phi[:N, 5], [e @ Phi[N]], [Phi[N, o] - r[N]]])
    wv = np.concatenate([np.full(N, w.Q[0, 0]), np.full(N, w.Q1[0, 0]), [w.P_N[0, 0]], [w.S_N[0, 0]]])
    H = L.T @ (wv[:, None] * L) + w.R[0, 0] * np.eye(N)
    g = L.T @ (wv * off)
    D, d0 = G[1:, 5, :], Phi[1:, 5]
    a, c, lim = w.Q_life * m.dt, np.log(2.0) / w.life_halving, cfg.action_limit

    def J(u):
        return u @ H @ u + 2 * g @ u + a * np.sum(np.expm1(c * (D @ u + d0)))

    u = np.zeros(N)
    for _ in range(40):
        f1 = a * c * np.exp(c * (D @ u + d0))
        grad = 2 * (H @ u + g) + D.T @ f1
        s = _box_qp(2 * H + D.T @ ((c * f1)[:, None] * D), grad, -lim - u, lim - u)
        t, J0 = 1.0, J(u)
        while J(u + t * s) > J0 + 1e-4 * t * (grad @ s) and t > 1e-10:
            t *= 0.5
        u = np.clip(u + t * s, -lim, lim)
        if np.max(np.abs(t * s)) < 1e-12 * max(1.0, np.max(np.abs(u))):
            break
    return u


def _episode(kw, seed):
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=seed)
    return env.unwrapped.config, episode_reference(env, 0), env.unwrapped.state.copy()


LINEAR = dict(thermal_model="linear", episode_steps=200, reference="random_steps", initial_state="rest",
              terminal_cost=True, Q1=1e8)


@pytest.mark.parametrize("q_life", [0.0, 1e7, 1e9])
def test_linear_closed_loop_equals_the_optimum_with_ageing(q_life):
    """A 30-step window with the ``"tail"`` terminal (the ageing after the horizon priced by the
    linear model's value function) costs the whole episode's optimum, and so does the full
    horizon (at ``Q_life = 0`` too: the paper's cost, where the expansion is off); at ``Q_life = 1e9`` the optimum "cools" the winding below ambient (negative ageing,
    ``J < 0``), which a controller that ignored the term could not find (the same MPC planning
    without it costs 1.020 × J* at 1e7 and J = +7.2e6 against J* = −1.3e7 at 1e9)."""
    kw = {**LINEAR, "Q_life": q_life}
    cfg, r, z0 = _episode(kw, 1)
    u = linear_optimum_with_ageing(cfg, r, z0)
    J_opt = simulate_inputs(cfg, u, r, z0)[0]
    for H in (30, cfg.episode_steps):
        J, _, pol = env_rollout(kw, 1, horizon=H, thermal_model="linear")
        assert pol.controller.terminal == "tail"
        assert J >= J_opt - 1e-9 * abs(J_opt)
        assert J == pytest.approx(J_opt, rel=1e-7)
    if q_life == 1e9:
        assert J_opt < 0


def test_full_horizon_plan_is_the_optimum_and_osqp_agrees():
    """Step 0 of the whole-episode window (the quadratic expansion of ``expm1`` iterated to its
    fixed point) is the optimal input sequence; the OSQP path (its weights on the temperature
    updated in place) reaches the same cost to its tolerance."""
    kw = {**LINEAR, "episode_steps": 120, "Q_life": 1e8, "action_limit": 0.4}
    cfg, r, z0 = _episode(kw, 2)
    u = linear_optimum_with_ageing(cfg, r, z0)
    assert np.sum(np.abs(u) >= 0.4 * (1 - 1e-9)) > 0  # bounds active
    ctl = MPCController(cfg, horizon=cfg.episode_steps, thermal_model="linear")
    ctl.reset(r)
    ctl.control(0, z0)
    np.testing.assert_allclose(ctl.last_plan(), u, rtol=0, atol=1e-7 * np.abs(u).max())
    J_opt = simulate_inputs(cfg, u, r, z0)[0]
    J_osqp, _, pol = env_rollout(kw, 2, horizon=cfg.episode_steps, thermal_model="linear", solver="osqp",
                                 osqp_settings={"eps_abs": 1e-7, "eps_rel": 1e-7}, max_iter=20000)
    assert J_osqp == pytest.approx(J_opt, rel=2e-5)


ABS = dict(thermal_model="abs", episode_steps=300, reference="random_steps", initial_state="rest",
           terminal_cost=True, Q1=1e8)


def test_abs_mpc_with_ageing_ages_less_and_costs_less_than_without():
    """At equal tracking weights the MPC that plans with ``Q_life`` heats the winding less than
    the same MPC planning without the term (the env counts the ageing of both), and its cost
    with the term is lower."""
    kw = {**ABS, "Q_life": 1e8}
    J_age, age, _ = env_rollout(kw, 1)
    env = gym.make("EMADegradation-v0", **kw)
    blind = MPCController(make_config(**{**kw, "Q_life": 0.0}))
    obs, _ = env.reset(seed=1)
    blind.reset(episode_reference(env, 0))
    J_blind = age_blind = 0.0
    for k in range(kw["episode_steps"]):
        u = blind.control(k, env.unwrapped.state)
        obs, rew, term, trunc, info = env.step(np.array([u / env.unwrapped.config.action_limit], dtype=np.float32))
        J_blind -= rew
        age_blind += info["ageing"]
    assert age < 0.8 * age_blind
    assert J_age < J_blind


HELDOUT_SINE = dict(episode_steps=3000, initial_state="random", terminal_cost=True, reference="sine",
                    reference_kwargs={"amplitude": 0.611, "period": 16.1645}, thermal_model="abs")


@pytest.mark.parametrize("q1, q_life, tol", [(1e8, 0.0, 1.01), (1e8, 1e4, 1.01), (0.0, 10.0, 1.002), (0.0, 1e3, 1.002)])
def test_abs_mpc_with_ageing_near_the_certified_optimum(q1, q_life, tol):
    """A held-out sine episode of the abs model (seed and kwargs of ``heldout_sine_00``): the MPC's
    closed-loop cost with the ageing term (env rollout) is above the certified lower bound and
    within ``tol`` of the optimum. The default terminal is the reweighted tail with the term, else
    the DARE (at ``Q1 = 0`` the plant-only one: the augmented DARE's cost 1.054 × J* at
    ``Q_life = 10``)."""
    kw = {**HELDOUT_SINE, "Q1": q1, "Q_life": q_life}
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=900015)
    opt = solve_optimal(env)
    J, _, pol = env_rollout(kw, 900015)
    assert pol.controller.terminal == ("reweighted" if q_life > 0 else "dare" if q1 > 0 else "dare_plant")
    assert opt.lower_bound <= J <= tol * opt.upper_bound
