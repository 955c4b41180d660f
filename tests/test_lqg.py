"""LQG (certainty equivalence, :mod:`controllers.lqg`) against independent references.

* separation: the closed loop built from the implementation (plant + estimator + gain, probed
  on basis vectors) has the eigenvalues of A − BK (``control.dlqr``) and A − LC (``control.dlqe``);
* expected cost: the closed-form terms equal a joint mean/covariance recursion of [z; ε] written
  here, and the Monte Carlo mean cost of the LQG on the linear model (simulated here, seeded)
  within its confidence interval; the LQG − full-state difference (common random numbers)
  matches the estimation term;
* zero noise, all six states measured with tiny V: the LQG's actions are the exact LQT's.
"""

from __future__ import annotations

import math

import control
import gymnasium as gym
import numpy as np
import pytest
import scipy.optimize

from controllers.estimation import SENSOR_NAMES, KalmanFilter, NoiseModel, SensorModel, output_matrix
from controllers.exact import exact_design
from controllers.lqg import LQGController, lqg_regulator_cost, regulator_gain
from controllers.policy import LQTPolicy
from controllers.problem import augmented_lq
from ema_env.cost import make_weights, stage_utility
from ema_env.model import EMAModel
from ema_env.params import EMAParameters

ALL6 = list(SENSOR_NAMES)


@pytest.fixture(scope="module")
def model() -> EMAModel:
    return EMAModel()


@pytest.fixture(scope="module")
def weights():
    return make_weights("regulate", Q1=1e8)


def _match(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between two eigenvalue lists after optimal pairing."""
    D = np.abs(a[:, None] - b[None, :])
    i, j = scipy.optimize.linear_sum_assignment(D)
    return float(D[i, j].max())


def _closed_loop_of_implementation(model, kf, K):
    """Φ with [z_{k+1}; ẑ_{k+1|k}] = Φ [z_k; ẑ_{k|k−1}], read off the code on basis vectors."""
    basis = np.eye(12)
    z, xi = basis[:, :6], basis[:, 6:]
    ctrl = LQGController(K, kf)
    ctrl.reset(xi)
    u = ctrl.act(z @ kf.C.T)
    xi_next = kf.predict(u[:, 0])
    z_next = z @ np.array(model.A).T + u @ np.array(model.B).T
    return np.hstack([z_next, xi_next]).T


@pytest.mark.parametrize("sensors", [("i_m", "theta_l", "d"), ALL6, ("theta_l", "d")])
def test_separation_eigenvalues(model, weights, sensors):
    _, K = regulator_gain(model, weights)
    nm = NoiseModel()
    kf = KalmanFilter(model, sensors, nm)
    L, _, est = control.dlqe(np.array(model.A), nm.G(model), output_matrix(sensors), nm.Qw, kf.V)
    Phi = _closed_loop_of_implementation(model, kf, K)
    expected = np.concatenate([np.linalg.eigvals(model.A - model.B @ K), np.linalg.eigvals(model.A - L @ kf.C)])
    assert _match(np.linalg.eigvals(Phi), expected) < 1e-7
    assert max(abs(expected)) < 1.0
    # and the estimator's own eigenvalues are dlqe's
    assert _match(np.linalg.eigvals(model.A - kf.steady.L @ kf.C), est) < 1e-8


def test_without_temperature_sensor_the_loop_keeps_the_unstable_d_mode(model, weights):
    """Plant structure: error modes eig(A1 − L_x C_x) and the open-loop A4 = 1 + 1e-5 — the LQG
    of the paper's outputs is not asymptotically stable (the d error drifts), as it must be."""
    _, K = regulator_gain(model, weights)
    kf = KalmanFilter(model, ["i_m", "theta_l"])
    Phi = _closed_loop_of_implementation(model, kf, K)
    nm = NoiseModel()
    Lx, _, _ = control.dlqe(np.array(model.A1), nm.G(model)[:5, :1], kf.C[:, :5], nm.Qw[:1, :1], kf.V)
    expected = np.concatenate([np.linalg.eigvals(model.A - model.B @ K),
                               np.linalg.eigvals(model.A1 - Lx @ kf.C[:, :5]), [model.A4[0, 0]]])
    assert _match(np.linalg.eigvals(Phi), expected) < 1e-7
    assert max(abs(np.linalg.eigvals(Phi))) == pytest.approx(math.exp(1e-5), abs=1e-9)


def test_regulator_gain_is_the_accurate_dare_solution(model, weights):
    """control.dlqr (scipy's Schur solver) lands near, not on, the solution here (the d mode at
    |λ| ≈ 1 + 1e-5, docs/model.md §3): same gain to 1e-3, but a larger DARE residual than ours."""
    from controllers.dare import dare_residual

    lq = augmented_lq(model, weights)
    K_ref, S_ref, _ = control.dlqr(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
    S, K = regulator_gain(model, weights)
    np.testing.assert_allclose(K, K_ref, rtol=1e-3)
    res = lambda P: np.linalg.norm(dare_residual(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu, P)) / np.linalg.norm(P)  # noqa: E731
    assert res(S) < 1e-10 and res(S) <= res(S_ref)
    assert max(abs(np.linalg.eigvals(lq.A - lq.B @ K))) < 1.0


# ---------------------------------------------------------------------------- expected cost
def _tv_gains(A, C, W, V, P0, N):
    """Textbook covariance recursion (independent of the implementation)."""
    M = []
    P = P0
    for _ in range(N):
        Mk = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
        M.append(Mk)
        P = A @ (P - Mk @ C @ P) @ A.T + W
    return M


def _reference_cost(model, weights, C, V, nm, gains, K, S, z0_mean, P0, N):
    """E[Σ U_k + z_NᵀSz_N] by propagating mean and covariance of χ = [z; ε], ε = z − ẑ_{k|k−1}:
    u = −K z + K(I − MC) ε − K M v, z+ = A z + B u + G n, ε+ = A(I − MC) ε − A M v + G n, and
    U = zᵀ(CyᵀQCy)z + uᵀRu + Q1 (E z + B2 u + g n)², g = [B2, 1] (the realised Δd)."""
    A, B = np.array(model.A), np.array(model.B)
    G, Qw = nm.G(model), nm.Qw
    E, B2 = np.array(model.E), np.array(model.B2)
    Cy = np.hstack([np.eye(5), np.zeros((5, 1))])
    Qx, R, Q1 = Cy.T @ weights.Q @ Cy, weights.R, weights.Q1
    g = np.array([[B2[0, 0], 1.0]])
    mu = np.concatenate([z0_mean, np.zeros(6)])
    Sig = np.block([[P0, P0], [P0, P0]])  # ε_0 = z_0 − z̄_0
    total = 0.0
    I = np.eye(6)
    for k in range(N):
        M = gains[0] if len(gains) == 1 else gains[k]
        # u and Δd as linear maps of [χ; v; n]
        Tu = np.hstack([-K, K @ (I - M @ C), -K @ M, np.zeros((1, 2))])
        Tz = np.hstack([I, np.zeros((6, 6)), np.zeros((6, V.shape[0])), np.zeros((6, 2))])
        Tdd = E @ Tz + B2 @ Tu + np.hstack([np.zeros((1, 12 + V.shape[0])), g])
        m_all = np.concatenate([mu, np.zeros(V.shape[0] + 2)])
        S_all = np.zeros((14 + V.shape[0],) * 2)
        S_all[:12, :12] = Sig
        S_all[12:12 + V.shape[0], 12:12 + V.shape[0]] = V
        S_all[12 + V.shape[0]:, 12 + V.shape[0]:] = Qw
        H = Tz.T @ Qx @ Tz + Tu.T @ R @ Tu + Tdd.T @ Q1 @ Tdd
        total += float(np.trace(H @ S_all) + m_all @ H @ m_all)
        Phi = np.block([[A - B @ K, B @ K @ (I - M @ C)], [np.zeros((6, 6)), A @ (I - M @ C)]])
        Gv = np.vstack([-B @ K @ M, -A @ M])
        Gn = np.vstack([G, G])
        mu = Phi @ mu
        Sig = Phi @ Sig @ Phi.T + Gv @ V @ Gv.T + Gn @ Qw @ Gn.T
    total += float(np.trace(S @ Sig[:6, :6]) + mu[:6] @ S @ mu[:6])
    return total


@pytest.mark.parametrize("case", ["steady", "time_varying", "plant"])
def test_expected_cost_formula_equals_joint_covariance_recursion(model, weights, case):
    S, K = regulator_gain(model, weights)
    nm = NoiseModel()
    z0 = np.array([0.1, 0.05, 0.0, 0.05, 0.0, 0.0])
    N = 150
    if case == "steady":
        kf = KalmanFilter(model, noise=nm)
        gains = [kf.steady.M]
    elif case == "time_varying":
        P0 = np.diag(np.square([0.2, 0.02, 0.5, 0.02, 0.5, 1.0]))
        kf = KalmanFilter(model, noise=nm, kind="time_varying", P0=P0)
        gains = _tv_gains(np.array(model.A), kf.C, kf.W, kf.V, P0, N)
    else:
        kf = KalmanFilter(model, ["i_m", "theta_l"], nm)
        gains = [np.vstack([kf.steady.M, np.zeros((1, 2))])]
    ref = _reference_cost(model, weights, kf.C, kf.V, nm, gains, K, S, z0, kf.P0, N)
    c = lqg_regulator_cost(model, weights, kf, N, z0)
    assert c.total == pytest.approx(ref, rel=1e-7)
    assert c.estimation > 0 and c.full_state < c.total


def _run_regulator(model, weights, kf, K, S, z0_mean, n_rows, N, seed):
    """LQG and full-state LQ on the same seeded noise (common random numbers)."""
    rng = np.random.default_rng(seed)
    A, B, C = np.array(model.A), np.array(model.B), output_matrix(kf.sensors)
    sv = np.array(kf.sensor_model.std)
    ev, U = np.linalg.eigh(kf.P0)
    z = z0_mean + rng.standard_normal((n_rows, 6)) @ (U * np.sqrt(np.clip(ev, 0, None))).T
    zf = z.copy()
    ctrl = LQGController(K, kf)
    ctrl.reset(z0_mean, n_rows)
    J, Jf = np.zeros(n_rows), np.zeros(n_rows)
    for _ in range(N):
        u = ctrl.act(z @ C.T + rng.standard_normal((n_rows, len(sv))) * sv)[:, 0]
        uf = -(zf @ K.T)[:, 0]
        w = rng.standard_normal(n_rows) * kf.noise.sigma_w
        wd = rng.standard_normal(n_rows) * kf.noise.sigma_d
        zn = z @ A.T + np.outer(u + w, B[:, 0])
        zfn = zf @ A.T + np.outer(uf + w, B[:, 0])
        zn[:, 5] += wd
        zfn[:, 5] += wd
        J += stage_utility(weights, model, z, u, 0.0, zn)[0]
        Jf += stage_utility(weights, model, zf, uf, 0.0, zfn)[0]
        z, zf = zn, zfn
    J += np.einsum("ij,jk,ik->i", z, S, z)
    Jf += np.einsum("ij,jk,ik->i", zf, S, zf)
    return J, Jf


@pytest.mark.parametrize(
    "T0, kind, P0_std, seed",
    [
        (1e-3, "steady", None, 20),  # the paper's unstable winding; stationary filter start
        (-1e-3, "time_varying", 0.0, 22),  # stable thermal mode, known initial state: sharp total
        (1e-3, "time_varying", [0.05, 0.005, 0.1, 0.005, 0.1, 0.5], 21),  # wide prior
    ],
)
def test_monte_carlo_cost_matches_the_formula(weights, T0, kind, P0_std, seed):
    """Mean LQG cost over 2000 seeded episodes vs lqg_regulator_cost (within 3 standard errors);
    the LQG − full-state difference on the same noise vs the estimation term."""
    model = EMAModel(EMAParameters(T0=T0))
    S, K = regulator_gain(model, weights)
    P0 = None if P0_std is None else np.diag(np.square(np.broadcast_to(P0_std, (6,))))
    kf = KalmanFilter(model, kind=kind, P0=P0)
    z0 = np.array([0.1, 0.05, 0.0, 0.05, 0.0, 0.0])
    n_rows, N = 2000, 300
    J, Jf = _run_regulator(model, weights, kf, K, S, z0, n_rows, N, seed=seed)
    c = lqg_regulator_cost(model, weights, kf, N, z0)
    se = J.std(ddof=1) / math.sqrt(n_rows)
    assert abs(J.mean() - c.total) < 3.0 * se, (J.mean(), c.total, se)
    assert se < 0.05 * c.total
    if T0 < 0:  # here the check is sharp enough to see each term of the formula
        assert min(c.realised_delta_d, c.process) > 10 * se
    diff = J - Jf  # the price of estimation, sharp with common random numbers
    se_d = diff.std(ddof=1) / math.sqrt(n_rows)
    assert abs(diff.mean() - c.estimation) < 3.0 * se_d, (diff.mean(), c.estimation, se_d)
    assert se_d < 0.1 * c.estimation
    se_f = Jf.std(ddof=1) / math.sqrt(n_rows)
    assert abs(Jf.mean() - c.full_state) < 3.0 * se_f


# ---------------------------------------------------------------------------- LQG = LQT
def _exact_lqt_rollout(model, design, z0):
    z = np.array(z0, float)
    zs, us = [], []
    for k in range(design.N):
        u = design.control(k, z)
        zs.append(z)
        us.append(u[0])
        z = model.step(z, u[0])
    return np.array(zs), np.array(us)


@pytest.mark.parametrize("kind", ["steady", "time_varying"])
def test_noise_free_full_state_lqg_equals_exact_lqt(model, kind):
    N = 400
    k = np.arange(N + 1)
    r = np.where(k < 200, 1.0, -0.5) + 0.2 * np.sin(0.03 * k)
    design = exact_design(model, make_weights("track", Q1=1e8), r)
    z0 = np.array([0.1, 0.2, 0.0, 0.2, 0.0, 3.0])
    zs, us = _exact_lqt_rollout(model, design, z0)
    sm = SensorModel(ALL6, std=[1e-7] * 6)
    if kind == "steady":  # exact prior: the innovations are zero, the estimate is the state
        kf = KalmanFilter(model, sm)
        prior, rtol = z0, 1e-13
    else:  # wrong prior, wide P0: the first update already lands on y to ~V/P0
        kf = KalmanFilter(model, sm, kind="time_varying", P0=np.eye(6))
        prior, rtol = np.zeros(6), 1e-11
    ctrl = LQGController(design, kf)
    ctrl.reset(prior)
    z = z0.copy()
    u_lqg = []
    for _ in range(N):
        u = ctrl.act(z)  # y = C z with C = I, noise-free
        u_lqg.append(u[0])
        z = model.step(z, u[0])
    np.testing.assert_allclose(u_lqg, us, rtol=rtol, atol=rtol * np.abs(us).max())
    with pytest.raises(RuntimeError, match="N = 400"):
        ctrl.act(z)


def test_noise_free_lqg_acts_like_lqt_policy_in_the_env(model):
    """Through the environment: the LQG fed y = C z (all states, float64 observations) takes the
    same actions as LQTPolicy(method="exact"); the filter is told the applied input info["u"]."""
    env = gym.make("EMADegradation-v0", reference="sine", episode_steps=300, observation_dtype=np.float64)
    try:
        obs, _ = env.reset(seed=0)
        pol = LQTPolicy(env, method="exact")
        design = pol.design(env.unwrapped.reference_trajectory)
        kf = KalmanFilter(env.unwrapped.model, SensorModel(ALL6, std=[1e-7] * 6), kind="time_varying", P0=np.eye(6))
        ctrl = LQGController(design, kf)
        ctrl.reset(np.zeros(6))
        limit = pol.action_limit
        for k in range(300):
            a_pol, _ = pol.predict(obs, episode_start=np.array([k == 0]))
            u = ctrl.act(obs[:6])
            a_lqg = np.clip(u / limit, -1, 1)
            np.testing.assert_allclose(a_lqg, a_pol, rtol=0, atol=1e-7)  # a_pol is float32
            obs, _, term, trunc, info = env.step(a_pol)
            ctrl.applied(info["u"])
            if term or trunc:
                break
        assert trunc and not term
    finally:
        env.close()


# ---------------------------------------------------------------------------- API
def test_controller_api(model, weights):
    _, K = regulator_gain(model, weights)
    kf = KalmanFilter(model)
    ctrl = LQGController(K, kf)
    assert ctrl.N is None
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.act(np.zeros(3))
    with pytest.raises(RuntimeError, match="follow act"):
        ctrl.reset(np.zeros(6), 4)
        ctrl.applied(0.0)
    u = ctrl.act(np.zeros((4, 3)))
    assert u.shape == (4, 1)
    np.testing.assert_allclose(ctrl.estimate, kf.estimate)
    ctrl.applied(np.ones((4, 1)))
    prior = kf.estimate
    ctrl.act(np.zeros((4, 3)))  # predicted with the applied input 1, not u
    expected_prior = model.step(prior, np.ones(4))
    kf2 = KalmanFilter(model)
    kf2.reset(expected_prior)
    np.testing.assert_allclose(kf.estimate, kf2.update(np.zeros((4, 3))), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match=r"\(m, 6\)"):
        LQGController(np.zeros((1, 5)), kf)
    with pytest.raises(ValueError, match="f is taken"):
        LQGController(exact_design(model, make_weights(), np.ones(11)), kf, f=np.zeros(10))
    with pytest.raises(ValueError, match="reset/update/predict"):
        LQGController(K, object())
    c = LQGController(K, kf, f=np.zeros(3))
    c.reset(np.zeros(6))
    for _ in range(3):
        c.act(np.zeros(3))
    with pytest.raises(RuntimeError, match="N = 3"):
        c.act(np.zeros(3))
