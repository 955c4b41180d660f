"""The exact finite-horizon LQT/LQR against an independent solution of the whole quadratic program.

The reference solution here never uses ``controllers``: it writes the cost (docs/model.md §2) as a sum of
squares of affine functions of the input sequence, with the states obtained by stacking the
dynamics (condensing), and solves the least-squares problem with ``numpy.linalg.lstsq``. The rate
of degradation is taken from the successive states, ``Δd_k = d_{k+1} − d_k``, as the environment
does, not from the ``E``/``B2`` matrices the controllers use.
"""

from __future__ import annotations

import types

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ema_env  # noqa: F401
from controllers import LQTPolicy, classical_design, exact_design, lq_design, optimal_cost, paper_design
from controllers.problem import AugmentedLQ, augmented_lq
from ema_env import EMAModel, make_weights


def condensed(A, B, z0, N):
    """z_k = Φ_k z0 + Γ_k u (u stacked, length N·m): returns lists of (Φ_k z0, Γ_k)."""
    n, m = B.shape
    free = [z0.copy()]
    Gam = [np.zeros((n, N * m))]
    for k in range(N):
        free.append(A @ free[-1])
        G = A @ Gam[-1]
        G[:, k * m : (k + 1) * m] += B
        Gam.append(G)
    return free, Gam


def qp_tracking_optimum(A, B, C, Q, R, Q1, S_N, P_N, r, z0, d_index, dN_row):
    """Minimum of J = Σ_k (C z_k − r_k)²Q + uᵀRu + Q1 (d_{k+1} − d_k)² + S_N (C z_N − r_N)² +
    P_N (dN_row · z_N)² over u, by least squares on the condensed problem. Returns (J*, u*)."""
    n, m = B.shape
    N = len(r) - 1
    free, Gam = condensed(A, B, z0, N)
    rows, rhs = [], []
    sq = np.sqrt
    for k in range(N):
        rows.append(sq(Q) * (C @ Gam[k]))
        rhs.append(sq(Q) * (r[k] - C @ free[k]))
        Ru = np.zeros((m, N * m))
        Ru[:, k * m : (k + 1) * m] = np.linalg.cholesky(R).T
        rows.append(Ru)
        rhs.append(np.zeros(m))
        e = np.zeros(n)
        e[d_index] = 1.0
        rows.append(sq(Q1) * (e @ (Gam[k + 1] - Gam[k]))[None, :])
        rhs.append(-sq(Q1) * np.atleast_1d(e @ (free[k + 1] - free[k])))
    rows.append(sq(S_N) * (C @ Gam[N]))
    rhs.append(sq(S_N) * (r[N] - C @ free[N]))
    rows.append(sq(P_N) * (dN_row @ Gam[N])[None, :])
    rhs.append(-sq(P_N) * np.atleast_1d(dN_row @ free[N]))
    M = np.vstack([np.atleast_2d(x) for x in rows])
    c = np.concatenate([np.atleast_1d(x).ravel() for x in rhs])
    u, *_ = np.linalg.lstsq(M, c, rcond=None)
    J = float(np.sum((M @ u - c) ** 2))
    return J, u


def ema_qp(model, Q1, r, z0, Q=4000.0, R=1.0):
    dN_row = np.concatenate([model.A3[0], [model.A4[0, 0] - 1.0]])  # docs/model.md §2: Δd_N
    C = model.C[0]
    return qp_tracking_optimum(model.A, model.B, C, Q, np.array([[R]]), Q1, Q, Q1, r, z0, 5, dN_row)


def closed_loop_cost(model, Q1, r, z0, design, Q=4000.0, R=1.0):
    """Roll the design out on z_{k+1} = A z + B u and add up the cost as in docs/model.md §2."""
    z = z0.copy()
    J = 0.0
    for k in range(len(r) - 1):
        u = design.control(k, z)
        zn = model.A @ z + model.B @ u
        J += Q * (z[3] - r[k]) ** 2 + R * float(u @ u) + Q1 * (zn[5] - z[5]) ** 2
        z = zn
    dN = model.A3[0] @ z[:5] + (model.A4[0, 0] - 1.0) * z[5]
    return J + Q * (z[3] - r[-1]) ** 2 + Q1 * dN**2


@pytest.mark.parametrize("Q1", [1e2, 1e8, 1e9])
def test_exact_lqt_equals_qp_on_ema(Q1):
    model = EMAModel()
    rng = np.random.default_rng(1)
    N = 60
    r = np.concatenate([np.zeros(10), np.ones(25), rng.uniform(-1, 1, N + 1 - 35)])
    z0 = np.array([0.2, 0.3, -0.5, 0.3, -0.5, 0.05])
    J_qp, u_qp = ema_qp(model, Q1, r, z0)
    design = exact_design(model, make_weights("track", Q1=Q1), r)
    assert design.cost_to_go(z0) == pytest.approx(J_qp, rel=1e-8)
    assert closed_loop_cost(model, Q1, r, z0, design) == pytest.approx(J_qp, rel=1e-8)
    # the optimal inputs themselves
    z = z0.copy()
    u_cl = []
    for k in range(N):
        u = design.control(k, z)
        u_cl.append(u[0])
        z = model.A @ z + model.B @ u
    np.testing.assert_allclose(u_cl, u_qp, rtol=1e-6, atol=1e-8 * np.abs(u_qp).max())


@pytest.mark.parametrize("Q1", [1e2, 1e9])
def test_optimal_cost_equals_qp_minimum(Q1):
    """``optimal_cost`` (the value function of the exact design) is the QP's minimum."""
    model = EMAModel()
    r = np.concatenate([np.zeros(5), np.ones(30), -0.3 * np.ones(16)])
    z0 = np.array([0.1, -0.2, 0.4, -0.2, 0.4, 0.02])
    J_qp, _ = ema_qp(model, Q1, r, z0)
    assert optimal_cost(model, make_weights("track", Q1=Q1), r, z0) == pytest.approx(J_qp, rel=1e-8)


def test_exact_lqr_equals_qp_on_ema():
    """task='regulate': x_kᵀ Q x_k with Q = 4000·I5 (eq. (6)); the QP writes it directly."""
    model = EMAModel()
    N = 40
    z0 = np.array([0.5, 0.4, -1.0, 0.4, -1.0, 0.1])
    Q, R, Q1 = 4000.0, 1.0, 1e8
    free, Gam = condensed(model.A, model.B, z0, N)
    rows, rhs = [], []
    for k in range(N):
        rows.append(np.sqrt(Q) * Gam[k][:5])
        rhs.append(-np.sqrt(Q) * free[k][:5])
        e = np.zeros((1, N))
        e[0, k] = np.sqrt(R)
        rows.append(e)
        rhs.append(np.zeros(1))
        rows.append(np.sqrt(Q1) * (Gam[k + 1][5] - Gam[k][5])[None])
        rhs.append(-np.sqrt(Q1) * np.atleast_1d(free[k + 1][5] - free[k][5]))
    dN = np.concatenate([model.A3[0], [model.A4[0, 0] - 1]])
    rows += [np.sqrt(Q) * Gam[N][:5], np.sqrt(Q1) * (dN @ Gam[N])[None]]
    rhs += [-np.sqrt(Q) * free[N][:5], -np.sqrt(Q1) * np.atleast_1d(dN @ free[N])]
    M, c = np.vstack(rows), np.concatenate([np.ravel(x) for x in rhs])
    u, *_ = np.linalg.lstsq(M, c, rcond=None)
    J_qp = float(np.sum((M @ u - c) ** 2))
    design = exact_design(model, make_weights("regulate", Q=Q, Q1=Q1), np.zeros(N + 1))
    assert design.cost_to_go(z0) == pytest.approx(J_qp, rel=1e-8)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 5),
    m=st.integers(1, 2),
    N=st.integers(1, 25),
)
def test_exact_design_equals_qp_random_systems(seed, n, m, N):
    """Random (A, B) (spectral radius up to 1.3, so some open-loop unstable), a random output row,
    a random 'degradation' row E with input term B2, random weights, reference and z0."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.3, 1.3) / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(1, n))
    E = rng.normal(size=(1, n))
    B2 = rng.normal(size=(1, m)) * 0.1
    Q, Q1, S_N, P_N = (float(x) for x in rng.uniform(0.1, 10.0, size=4))
    L = rng.normal(size=(m, m))
    R = L @ L.T + 0.1 * np.eye(m)
    r = rng.normal(size=N + 1)
    z0 = rng.normal(size=n)
    # Independent QP: degradation rows from E z_k + B2 u_k, terminal E z_N.
    free, Gam = condensed(A, B, z0, N)
    rows, rhs = [], []
    for k in range(N):
        rows.append(np.sqrt(Q) * (C @ Gam[k]))
        rhs.append(np.sqrt(Q) * (r[k] - C @ free[k]))
        Ru = np.zeros((m, N * m))
        Ru[:, k * m : (k + 1) * m] = np.linalg.cholesky(R).T
        rows.append(Ru)
        rhs.append(np.zeros(m))
        Bu = np.zeros((1, N * m))
        Bu[:, k * m : (k + 1) * m] = B2
        rows.append(np.sqrt(Q1) * (E @ Gam[k] + Bu))
        rhs.append(-np.sqrt(Q1) * (E @ free[k]))
    rows += [np.sqrt(S_N) * (C @ Gam[N]), np.sqrt(P_N) * (E @ Gam[N])]
    rhs += [np.sqrt(S_N) * (r[N] - C @ free[N]), -np.sqrt(P_N) * (E @ free[N])]
    M = np.vstack(rows)
    c = np.concatenate([np.ravel(x) for x in rhs])
    u, *_ = np.linalg.lstsq(M, c, rcond=None)
    J_qp = float(np.sum((M @ u - c) ** 2))

    # The recursion under test gets the same problem in its z-form (controllers.problem).
    lq = AugmentedLQ(
        A=A, B=B, Qz=Q * C.T @ C + Q1 * E.T @ E, Nzu=Q1 * E.T @ B2, Ru=R + Q1 * B2.T @ B2,
        P_N=S_N * C.T @ C + P_N * E.T @ E, Cy=C, Qy=np.array([[Q]]), Sy_N=np.array([[S_N]]), task="track",
    )
    if m == 1:  # and for scalar inputs, augmented_lq builds exactly that from a model + weights
        model = types.SimpleNamespace(A=A, B=B, C=C, E=E, B2=B2)
        lq2 = augmented_lq(model, make_weights("track", Q=Q, R=R[0, 0], Q1=Q1, S_N=S_N, P_N=P_N))
        for name in ("Qz", "Nzu", "Ru", "P_N"):
            np.testing.assert_allclose(getattr(lq2, name), getattr(lq, name), rtol=1e-12, atol=1e-14)
    design = lq_design(lq, r)
    assert design.cost_to_go(z0) == pytest.approx(J_qp, rel=1e-8, abs=1e-10)


def test_env_return_with_exact_lqt_equals_minus_qp_optimum_and_others_are_not_better():
    """In EMADegradation-v0 with terminal_cost=True the exact LQT's return is −J* of the QP;
    the paper's and the classical controllers' costs are never below it."""
    N = 80
    Q1 = 1e8
    ref = np.concatenate([np.zeros(5), np.linspace(0, 1, 30), np.ones(N + 1 - 35)])
    env = gym.make(
        "EMADegradation-v0", reference=ref, episode_steps=N, terminal_cost=True, Q1=Q1,
        observation_dtype=np.float64,
    )
    J_qp, _ = ema_qp(env.unwrapped.model, Q1, ref, np.zeros(6))
    costs = {}
    for method in ("exact", "paper", "classical"):
        pol = LQTPolicy(env, method=method)
        obs, _ = env.reset(seed=0)
        ret, start = 0.0, True
        for _ in range(N):
            a, _ = pol.predict(obs, episode_start=np.array([start]))
            start = False
            obs, rew, term, trunc, _ = env.step(a)
            ret += rew
        assert trunc and not term
        costs[method] = -ret
    assert costs["exact"] == pytest.approx(J_qp, rel=1e-8)
    assert costs["paper"] >= J_qp * (1 - 1e-9)
    assert costs["classical"] >= J_qp * (1 - 1e-9)


def test_paper_and_classical_designs_are_feasible_but_not_below_qp():
    model = EMAModel()
    r = np.ones(51)
    z0 = np.zeros(6)
    for Q1 in (1e2, 1e8, 1e9):
        J_qp, _ = ema_qp(model, Q1, r, z0)
        w = make_weights("track", Q1=Q1)
        for d in (paper_design(model, w, r), classical_design(model, w, r)):
            assert closed_loop_cost(model, Q1, r, z0, d) >= J_qp * (1 - 1e-10)
