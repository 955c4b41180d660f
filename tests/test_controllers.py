"""Controllers against independent references: python-control, direct transcriptions of the
paper's printed equations, long value iterations, perturbation tests and the paper's claims."""

from __future__ import annotations

import warnings

import control
import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rollout import episode_cost
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import ema_env  # noqa: F401
from controllers import (
    DAREError,
    LQTPolicy,
    causal_gain,
    classical_design,
    exact_design,
    paper_design,
    paper_steady_state,
    riccati_gains,
    solve_dare,
    steady_state_design,
)
from controllers.problem import augmented_lq, plant_lq
from ema_env import EMAModel, EMAParameters, make_weights
from ema_env.sb3 import make_sb3_vec_env


def residual(A, B, Q, R, S, P):
    """DARE residual, written out here (not imported)."""
    G = A.T @ P @ B + S
    return A.T @ P @ A - G @ np.linalg.inv(R + B.T @ P @ B) @ G.T + Q - P


# ----------------------------------------------------------------------------------- DARE
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 6), m=st.integers(1, 3))
def test_solve_dare_matches_python_control_dlqr(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.2, 1.5) / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
    B = rng.normal(size=(n, m))
    Lq = rng.normal(size=(n, n))
    Q = Lq @ Lq.T + 0.5 * np.eye(n)
    Lr = rng.normal(size=(m, m))
    R = Lr @ Lr.T + 0.5 * np.eye(m)
    S = 0.1 * rng.normal(size=(n, m))
    P, K = solve_dare(A, B, Q, R, S)
    K_ref, P_ref, _ = control.dlqr(A, B, Q, R, S)
    np.testing.assert_allclose(K, K_ref, rtol=1e-7, atol=1e-9 * max(1.0, np.abs(K_ref).max()))
    np.testing.assert_allclose(P, P_ref, rtol=1e-7, atol=1e-9 * np.abs(P_ref).max())


def test_classical_ema_gain_matches_dlqr():
    m = EMAModel()
    w = make_weights("track", Q1=1e8)
    lq = plant_lq(m, w)
    P, K = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru)
    K_ref, _, _ = control.dlqr(m.A1, m.B1, 4000.0 * m.C1.T @ m.C1, np.array([[1.0]]))
    np.testing.assert_allclose(K, K_ref, rtol=1e-6)


@pytest.mark.parametrize("Q1", [1e2, 1e8, 1e9])
def test_solve_dare_on_ema_is_stabilising_and_accurate(Q1):
    m = EMAModel()
    lq = augmented_lq(m, make_weights("track", Q1=Q1))
    P, K = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
    rel = np.linalg.norm(residual(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu, P)) / np.linalg.norm(P)
    assert rel <= 1e-10
    assert np.max(np.abs(np.linalg.eigvals(lq.A - lq.B @ K))) < 1.0
    assert np.allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P).max()
    # gain is the one the DARE's P implies
    K_from_P = np.linalg.solve(lq.Ru + lq.B.T @ P @ lq.B, lq.B.T @ P @ lq.A + lq.Nzu.T)
    np.testing.assert_allclose(K, K_from_P, rtol=1e-10)


def test_solve_dare_q1_1e2_equals_converged_value_iteration():
    """The stabilising solution is the limit of the Riccati difference equation from P_N = 0;
    with the degradation mode at 1 − 1e-5 that takes ~10^6 steps (cheap in the compiled kernel)."""
    m = EMAModel()
    lq = augmented_lq(m, make_weights("track", Q1=1e2))
    P, K = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
    zero = type(lq)(**{**lq.__dict__, "P_N": np.zeros((6, 6))})
    Kt, _, P0 = riccati_gains(zero, 3_000_000)
    np.testing.assert_allclose(P0, P, rtol=1e-6, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(Kt[0], K, rtol=1e-6, atol=1e-9 * np.abs(K).max())


def test_scipy_alone_is_not_trusted_on_ema_q1_1e2():
    """docs/model.md §3: scipy's solver may return a non-stabilising answer here; solve_dare must not."""
    import scipy.linalg

    m = EMAModel()
    lq = augmented_lq(m, make_weights("track", Q1=1e2))
    P, K = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
    rho = np.max(np.abs(np.linalg.eigvals(lq.A - lq.B @ K)))
    try:
        Ps = scipy.linalg.solve_discrete_are(lq.A, lq.B, lq.Qz, lq.Ru, s=lq.Nzu)
        Ks = np.linalg.solve(lq.Ru + lq.B.T @ Ps @ lq.B, lq.B.T @ Ps @ lq.A + lq.Nzu.T)
        rho_s = np.max(np.abs(np.linalg.eigvals(lq.A - lq.B @ Ks)))
        res_s = np.linalg.norm(residual(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu, Ps)) / np.linalg.norm(Ps)
        if rho_s < 1 and res_s <= 1e-10:  # scipy got it right: then both must agree
            np.testing.assert_allclose(P, Ps, rtol=1e-6)
    except np.linalg.LinAlgError:
        pass
    assert rho < 1.0


def test_solve_dare_raises_when_no_stabilising_solution():
    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode 2 is uncontrollable
    with pytest.raises(DAREError, match="not stabilisable"):
        solve_dare(A, B, np.eye(2), np.eye(1))


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.eye(2), np.ones((3, 1)), np.eye(2), np.eye(1)), "B must have 2 rows"),
        ((np.ones((2, 3)), np.ones((2, 1)), np.eye(2), np.eye(1)), "A must be square"),
        ((np.eye(2), np.ones((2, 1)), np.eye(3), np.eye(1)), "Q must have shape"),
        ((np.eye(2), np.ones((2, 1)), np.array([[1, 2], [0, 1]]), np.eye(1)), "Q must be symmetric"),
        ((np.eye(2), np.ones((2, 1)), np.eye(2), -np.eye(1)), "R must be positive definite"),
        ((np.eye(2) * np.nan, np.ones((2, 1)), np.eye(2), np.eye(1)), "A must be finite"),
    ],
)
def test_solve_dare_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        solve_dare(*args)


# ----------------------------------------------------------------- finite → infinite horizon
@pytest.mark.parametrize(
    "case, Ns, final_tol",
    [
        ("classical", (20, 100, 1000), 1e-9),  # plant only: fast modes
        ("stable_thermal", (20, 200, 2000), 1e-9),  # T0 = -0.5 s⁻¹: the thermal mode decays
        ("ema", (1_000, 100_000, 1_000_000, 2_000_000), 1e-9),  # |λ_d| = 1 + 1e-5: slow
    ],
)
def test_finite_horizon_gains_converge_to_infinite_horizon(case, Ns, final_tol):
    if case == "classical":
        lq = plant_lq(EMAModel(), make_weights("track", Q1=1e8))
    elif case == "stable_thermal":
        lq = augmented_lq(EMAModel(EMAParameters(T0=-0.5)), make_weights("track", Q1=1e8))
    else:
        lq = augmented_lq(EMAModel(), make_weights("track", Q1=1e8))
    _, K_inf = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
    errs = []
    for N in Ns:
        K, _, _ = riccati_gains(lq, N)
        errs.append(np.abs(K[0] - K_inf).max() / np.abs(K_inf).max())
    assert errs[0] > errs[-1]
    assert all(a >= b for a, b in zip(errs, errs[1:]))
    assert errs[-1] <= final_tol


# ------------------------------------------------------------ the paper's equations as printed
def paper_lqt_transcription(A1, A2, A3, A4, B1, C1, Q, R, Q1, SNbar, PNbar, r):
    """Eqs. (33)-(39) typed from the paper (docs/model.md §2 typos fixed), one numpy call per symbol."""
    n = A1.shape[0]
    N = len(r) - 1
    I = np.eye(n)
    Ri = np.linalg.inv(R)
    S = C1.T @ SNbar @ C1 + A3.T @ PNbar @ A3
    P = A3.T @ PNbar @ (A4 - np.eye(1))
    v = C1.T @ SNbar * r[N]  # v_N = +C1ᵀ S̄_N r_N
    Kx, Kd, ff = [None] * N, [None] * N, [None] * N
    for k in range(N - 1, -1, -1):
        Minv = np.linalg.inv(R + B1.T @ S @ B1)
        Kx[k] = Minv @ B1.T @ (S @ A1 + P @ A3)  # (37)
        Kd[k] = Minv @ B1.T @ (S @ A2 + P @ A4)  # (38)
        ff[k] = (Minv @ B1.T @ v)[:, 0]  # (39)·v_{k+1}
        W = np.linalg.inv(I + B1 @ Ri @ B1.T @ S)
        S_new = (C1.T @ Q @ C1 + A3.T @ Q1 @ A3 + A1.T @ S @ W @ (A1 - B1 @ Ri @ B1.T @ P @ A3)
                 + A1.T @ P @ A3)  # (33)
        P_new = (A1.T @ S @ W @ (A2 - B1 @ Ri @ B1.T @ P @ A4) + A1.T @ P @ A4
                 + A3.T @ Q1 @ (A4 - np.eye(1)))  # (34)
        v = A1.T @ v - A1.T @ S @ W @ B1 @ Ri @ B1.T @ v + C1.T @ Q * r[k]  # (35)
        S, P = S_new, P_new
    return np.array(Kx), np.array(Kd), np.array(ff)


@pytest.mark.parametrize("Q1", [0.0, 1e2, 1e8, 1e9])
def test_paper_recursion_matches_direct_transcription(Q1):
    m = EMAModel()
    rng = np.random.default_rng(3)
    r = rng.uniform(-1, 1, 41)
    Q, R = np.array([[4000.0]]), np.array([[1.0]])
    Kx, Kd, ff = paper_lqt_transcription(m.A1, m.A2, m.A3, m.A4, m.B1, m.C1, Q, R, np.array([[Q1]]),
                                         Q, np.array([[Q1]]), r)
    d = paper_design(m, make_weights("track", Q1=Q1), r)
    np.testing.assert_allclose(d.K[:, :, :5], Kx, rtol=1e-9, atol=1e-12 * np.abs(Kx).max())
    np.testing.assert_allclose(d.K[:, :, 5:], Kd, rtol=1e-9, atol=1e-12 * max(np.abs(Kd).max(), 1e-30))
    np.testing.assert_allclose(d.f, ff, rtol=1e-9, atol=1e-12 * np.abs(ff).max())


def test_paper_lqr_matches_direct_transcription():
    """task='regulate': (16)-(17), (20)-(21) are (33)-(34), (37)-(38) with C1ᵀQC1 → Q, r = 0."""
    m = EMAModel()
    Q = 4000.0 * np.eye(5)
    R = np.array([[1.0]])
    Q1 = np.array([[1e8]])
    Kx, Kd, _ = paper_lqt_transcription(m.A1, m.A2, m.A3, m.A4, m.B1, np.eye(5), Q, R, Q1, Q, Q1, np.zeros(31))
    d = paper_design(m, make_weights("regulate", Q=4000.0, Q1=1e8), np.zeros(31))
    # cond(I + B1R⁻¹B1ᵀS_k) reaches ~3e7 with Q = 4000·I5, so two correct implementations of
    # the same printed formula differ by ~1e-9 relative after 30 stages: compare to 1e-7.
    np.testing.assert_allclose(d.K[:, :, :5], Kx, rtol=1e-7, atol=1e-10 * np.abs(Kx).max())
    np.testing.assert_allclose(d.K[:, :, 5:], Kd, rtol=1e-7, atol=1e-10 * np.abs(Kd).max())
    np.testing.assert_array_equal(d.f, 0.0)


def test_without_degradation_weight_paper_exact_and_classical_coincide():
    """With Q1 = 0 nothing in the cost depends on d, and d does not act on x (A2 = 0): all three
    designs are the standard LQT of the plant, by three different code paths."""
    m = EMAModel()
    r = np.random.default_rng(0).uniform(-1, 1, 101)
    w = make_weights("track", Q1=0.0)
    dp, de, dc = paper_design(m, w, r), exact_design(m, w, r), classical_design(m, w, r)
    for d in (dp, de):
        np.testing.assert_allclose(d.K, dc.K, rtol=1e-8, atol=1e-10 * np.abs(dc.K).max())
        np.testing.assert_allclose(d.f, dc.f, rtol=1e-8, atol=1e-10 * np.abs(dc.f).max())


def test_paper_steady_state_without_degradation_is_dlqr():
    m = EMAModel()
    S, P, Kx, Kd = paper_steady_state(m, make_weights("track", Q1=0.0))
    K_ref, S_ref, _ = control.dlqr(m.A1, m.B1, 4000.0 * m.C1.T @ m.C1, np.array([[1.0]]))
    np.testing.assert_allclose(Kx, K_ref, rtol=1e-7)
    np.testing.assert_array_equal(Kd, 0.0)


def test_paper_steady_state_is_the_limit_of_its_recursion():
    m = EMAModel()
    w = make_weights("track", Q1=1e8)
    S, P, Kx, Kd = paper_steady_state(m, w)
    d = paper_design(m, w, np.zeros(20001))
    np.testing.assert_allclose(d.K[0, :, :5], Kx, rtol=1e-9)
    np.testing.assert_allclose(d.K[0, :, 5:], Kd, rtol=1e-6)


# ------------------------------------------------------------------------------- causal LQT
def discounted_cost(m, Q1, gamma, Kz, Kw, r, z0, steps):
    z = z0.copy()
    J = 0.0
    g = 1.0
    for _ in range(steps):
        u = -(Kz @ z)[0] - (Kw[:, 0] * r)[0]
        zn = m.A @ z + m.B[:, 0] * u
        J += g * (4000.0 * (z[3] - r) ** 2 + u * u + Q1 * (zn[5] - z[5]) ** 2)
        g *= gamma
        z = zn
    return J


def test_causal_gain_is_locally_optimal_for_its_discounted_cost():
    """For a constant reference (the generator F = 1 is then exact) no perturbed gain does better."""
    m = EMAModel()
    gamma = 0.99
    Kz, Kw = causal_gain(m, make_weights("track", Q1=1e8), gamma=gamma)
    z0 = np.array([0.0, 0.2, 0.0, 0.2, 0.0, 0.0])
    steps = 3000  # gamma**3000 ~ 1e-13
    J0 = discounted_cost(m, 1e8, gamma, Kz, Kw, 1.0, z0, steps)
    rng = np.random.default_rng(0)
    for _ in range(4):
        dz = rng.normal(size=Kz.shape) * 1e-3 * np.abs(Kz)
        dw = rng.normal(size=Kw.shape) * 1e-3 * np.abs(Kw)
        assert discounted_cost(m, 1e8, gamma, Kz + dz, Kw + dw, 1.0, z0, steps) >= J0 * (1 - 1e-12)


def test_causal_gain_requires_discount_below_one():
    with pytest.raises(DAREError):
        causal_gain(EMAModel(), make_weights("track"), gamma=1.0)
    with pytest.raises(ValueError, match="gamma"):
        causal_gain(EMAModel(), make_weights("track"), gamma=1.5)


# ------------------------------------------------------------------- steady-state design, solve_dare's info
def test_steady_state_design_is_dlqr_with_the_backward_feedforward():
    """On a stable thermal model (T0 < 0, well conditioned): the gain is python-control's dlqr of
    the augmented cost written out here, and the feed-forward the backward recursion by hand."""
    m = EMAModel(EMAParameters(T0=-0.5))
    w = make_weights("track", Q1=1e8)
    E = np.hstack([m.A3, m.A4 - np.eye(1)])
    C = np.hstack([m.C1, np.zeros((1, 1))])
    Qz = C.T @ (4000.0 * C) + E.T @ (1e8 * E)
    Qz = 0.5 * (Qz + Qz.T)
    Nzu = E.T * 1e8 @ m.B2
    Ru = np.eye(1) + m.B2.T @ (1e8 * m.B2)
    K_ref, P_ref, _ = control.dlqr(m.A, m.B, Qz, Ru, Nzu)
    r = np.r_[np.zeros(20), np.ones(40), -0.5 * np.ones(41)]
    design = steady_state_design(m, w, r)
    np.testing.assert_allclose(design.K[0], K_ref, rtol=1e-8)
    # v_N = Cᵀ S̄_N r_N, v_k = Cᵀ Q r_k + (A − B K)ᵀ v_{k+1}, f_k = (Ru + BᵀPB)⁻¹ Bᵀ v_{k+1}
    Phi = m.A - m.B @ K_ref
    Minv_Bt = np.linalg.solve(Ru + m.B.T @ P_ref @ m.B, m.B.T)
    v = C[0] * 4000.0 * r[-1]
    f = np.empty(len(r) - 1)
    for k in range(len(r) - 2, -1, -1):
        f[k] = (Minv_Bt @ v)[0]
        v = C[0] * 4000.0 * r[k] + Phi.T @ v
    np.testing.assert_allclose(design.f[:, 0], f, rtol=1e-8, atol=1e-10 * np.abs(f).max())


@pytest.mark.parametrize("Q1", [1e2, 1e8])
def test_solve_dare_info_reports_its_residual_and_spectral_radius(Q1):
    lq = augmented_lq(EMAModel(), make_weights("track", Q1=Q1))
    P, K, info = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu, return_info=True)
    G = lq.A.T @ P @ lq.B + lq.Nzu
    res = lq.A.T @ P @ lq.A - G @ np.linalg.solve(lq.Ru + lq.B.T @ P @ lq.B, G.T) + lq.Qz - P
    assert info.residual == pytest.approx(np.linalg.norm(res) / np.linalg.norm(P), rel=1e-6, abs=1e-15)
    assert info.residual <= 1e-10
    assert info.spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(lq.A - lq.B @ K)).max(), rel=1e-12)
    assert info.spectral_radius < 1.0
    assert info.method in ("scipy", "scipy+newton", "sda+newton")
    assert (info.iterations == 0) == (info.method == "scipy")


# --------------------------------------------------------------------------------- LQTPolicy
def run_episode(env, pol, seed):
    """The episode's return, ``Σ reward = −J``."""
    return -episode_cost(env, pol, seed)


@pytest.mark.parametrize("method, horizon", [
    ("exact", "finite"), ("exact", "infinite"), ("paper", "finite"), ("paper", "infinite"),
    ("causal", "infinite"), ("classical", "finite"), ("classical", "infinite"),
])
def test_policy_runs_under_sb3_evaluate_policy(method, horizon):
    kw = dict(episode_steps=200, reference="square", reference_kwargs={"period": 1.0})
    env = gym.make("EMADegradation-v0", **kw)
    pol = LQTPolicy(env, method=method, horizon=horizon)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "not wrapped with a Monitor"
        mean, std = evaluate_policy(pol, env, n_eval_episodes=2)
    # the same policy stepped by hand gives the same return (deterministic, same reference)
    pol2 = LQTPolicy(env, method=method, horizon=horizon)
    # (DummyVecEnv, which evaluate_policy wraps the env in, stores rewards as float32)
    assert mean == pytest.approx(run_episode(env, pol2, seed=None), rel=1e-6)
    assert std == pytest.approx(0.0, abs=1e-9 * abs(mean))


def test_policy_batched_over_vec_envs_equals_single_env_runs():
    """SB3 DummyVecEnv and our batched adapter, 3 envs with different random_steps references."""
    kw = dict(episode_steps=150, initial_state="random")
    singles = []
    for i in range(3):
        env = gym.make("EMADegradation-v0", **kw)
        singles.append(run_episode(env, LQTPolicy(env, "exact"), seed=100 + i))
    venv = make_sb3_vec_env(n_envs=3, seed=100, **kw)
    pol = LQTPolicy(venv, "exact")
    obs = venv.reset()
    rets = np.zeros(3)
    starts = np.ones(3, dtype=bool)
    for _ in range(150):
        a, _ = pol.predict(obs, episode_start=starts)
        obs, rew, dones, _ = venv.step(a)
        rets += rew
        starts = dones
    np.testing.assert_allclose(rets, singles, rtol=1e-9)

    def make(i):
        def f():
            e = gym.make("EMADegradation-v0", **kw)
            e.reset(seed=100 + i)
            return e
        return f

    dv = DummyVecEnv([make(i) for i in range(3)])
    dv.seed(100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rewards, _ = evaluate_policy(LQTPolicy(dv, "exact"), dv, n_eval_episodes=3, return_episode_rewards=True)
    np.testing.assert_allclose(sorted(rewards), sorted(singles), rtol=1e-6)  # float32 rewards


def test_policy_sees_through_vecnormalize():
    kw = dict(episode_steps=100, reference="constant")
    env = gym.make("EMADegradation-v0", **kw)
    ref = run_episode(env, LQTPolicy(env, "exact"), seed=0)
    venv = VecNormalize(make_sb3_vec_env(n_envs=1, seed=0, **kw), norm_reward=False)
    venv.training = False
    venv.obs_rms.mean[:] = 0.3
    venv.obs_rms.var[:] = 4.0
    pol = LQTPolicy(venv, "exact")
    obs = venv.reset()
    total = 0.0
    for k in range(100):
        a, _ = pol.predict(obs, episode_start=np.array([k == 0]))
        obs, rew, _, _ = venv.step(a)
        total += venv.get_original_reward()[0]
    assert total == pytest.approx(ref, rel=1e-6)


def test_policy_clips_and_counts():
    env = gym.make("EMADegradation-v0", reference="constant", episode_steps=50, action_limit=2.0, Q1=1e2)
    pol = LQTPolicy(env, "exact")
    run_episode(env, pol, seed=0)
    assert 0.0 < pol.clip_fraction <= 1.0
    assert pol.n_predictions == 50


def test_policy_regulate_is_lqr_and_drives_state_to_zero():
    env = gym.make("EMADegradation-v0", task="regulate", episode_steps=2000, observation_dtype=np.float64)
    for method in ("exact", "paper", "causal", "classical"):
        pol = LQTPolicy(env, method, horizon="infinite" if method == "causal" else "finite")
        obs, _ = env.reset(seed=1)
        x0 = np.abs(obs[:5]).max()
        for k in range(1500):
            a, _ = pol.predict(obs, episode_start=np.array([k == 0]))
            obs, *_ = env.step(a)
        assert np.abs(obs[:5]).max() < 1e-2 * x0


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "lqg"}, "method must be one of"),
    ({"horizon": "forever"}, "horizon must be one of"),
    ({"method": "causal", "horizon": "finite"}, "infinite-horizon"),
    ({"method": "exact", "gamma": 0.9}, "gamma and F apply"),
    ({"method": "causal", "F": np.eye(3)}, "F must be 1x1"),
])
def test_policy_bad_arguments(kwargs, match):
    env = gym.make("EMADegradation-v0")
    with pytest.raises(ValueError, match=match):
        LQTPolicy(env, **kwargs)


def test_policy_rejects_foreign_env_and_bad_obs():
    with pytest.raises(ValueError, match="EMADegradation-v0"):
        LQTPolicy(gym.make("Pendulum-v1"))
    env = gym.make("EMADegradation-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="observation must have shape"):
        LQTPolicy(env).predict(np.zeros(3))


def test_causal_lqt_with_preview_approaches_the_full_information_optimum():
    """A longer preview window can only help the causal tracker; with 0.5 s of preview it is within
    2 % of the exact LQT, which knows the whole reference (terminal term included in both costs)."""
    from train.evaluation import Scenario, evaluate, make_policies

    costs = {}
    for H in (0, 10, 50):
        kw = dict(episode_steps=1500, reference="random_steps", preview_steps=H, terminal_cost=True)
        rows = evaluate([Scenario("s", "t", kw, 3)], make_policies(["exact", "causal"]))["rows"]
        costs[H] = {r["policy"]: r["J"] for r in rows}
    ratios = [costs[H]["causal"] / costs[H]["exact"] for H in (0, 10, 50)]
    assert ratios[0] > ratios[1] > ratios[2]
    assert ratios[2] <= 1.02
