"""Kalman filters of :mod:`controllers.estimation` against independent references.

References: ``control.dlqe`` (steady-state gain), the Gaussian conditional mean and covariance of
the whole stacked trajectory (time-varying filter), and Monte Carlo on the linear augmented model
simulated here with seeded noise (NEES, NIS, innovation whiteness, drift variance). Each
statistical check is paired with a mis-specified filter that must fail it.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.stats

from controllers.estimation import (
    DEFAULT_SENSOR_STD,
    DEFAULT_SENSORS,
    SENSOR_NAMES,
    KalmanFilter,
    NoiseModel,
    NotDetectableError,
    SensorModel,
    is_detectable,
    output_matrix,
    steady_state_kalman,
    undetectable_modes,
)
from ema_env.model import EMAModel
from ema_env.params import EMAParameters

ALL6 = list(SENSOR_NAMES)


@pytest.fixture(scope="module")
def model() -> EMAModel:
    return EMAModel()


def _psd_sqrt(P: np.ndarray) -> np.ndarray:
    ev, U = np.linalg.eigh(0.5 * (P + P.T))
    return U * np.sqrt(np.clip(ev, 0.0, None))


def _simulate(model, kf, n_rows, n_steps, seed, z0_mean=None, u_fn=None):
    """Run the linear augmented model z+ = A z + B (u + w) + e_d w_d, y = C z + v (noise drawn
    here, matrices from the model, not the filter) with the filter in the loop. Returns the true
    states, the filtered estimates, the filter's P_{k|k}, innovations and NIS per step."""
    rng = np.random.default_rng(seed)
    A, B = np.array(model.A), np.array(model.B)
    C = output_matrix(kf.sensors)
    sv = np.array([kf.sensor_model.std[j] for j in range(len(kf.sensors))])
    sw, sd = kf.noise.sigma_w, kf.noise.sigma_d
    mean = np.zeros(6) if z0_mean is None else np.asarray(z0_mean, float)
    z = mean + rng.standard_normal((n_rows, 6)) @ _psd_sqrt(kf.P0).T
    kf.reset(mean, n_rows)
    Z, Zh, Pp, E, NIS, S = [], [], [], [], [], []
    for k in range(n_steps):
        y = z @ C.T + rng.standard_normal((n_rows, len(sv))) * sv
        zh = kf.update(y)
        Z.append(z.copy())
        Zh.append(zh)
        Pp.append(kf.P)
        E.append(kf.innovation)
        NIS.append(kf.nis())
        S.append(kf.innovation_cov)
        u = np.zeros(n_rows) if u_fn is None else u_fn(k, zh)
        kf.predict(u)
        w = rng.standard_normal(n_rows) * sw
        z = z @ A.T + np.outer(u + w, B[:, 0])
        z[:, 5] += rng.standard_normal(n_rows) * sd
    return np.array(Z), np.array(Zh), np.array(Pp), np.array(E), np.array(NIS), np.array(S)


def _nees(Z, Zh, Pp):
    """ε_k = e_kᵀ P_k⁻¹ e_k (n_steps, n_rows) by an eigen-solve (P is ill-conditioned, ~1e12)."""
    out = np.empty(Z.shape[:2])
    for k in range(Z.shape[0]):
        ev, U = np.linalg.eigh(Pp[k])
        q = (Z[k] - Zh[k]) @ U
        out[k] = np.sum(q * q / ev, axis=1)
    return out


def _chi2_band(dim, n_runs, prob=0.95):
    """Interval of the run-average of n_runs χ²(dim) variables with probability ``prob``."""
    a = (1 - prob) / 2
    return (scipy.stats.chi2.ppf(a, dim * n_runs) / n_runs, scipy.stats.chi2.ppf(1 - a, dim * n_runs) / n_runs)


def _whiteness_exceedance(E, n_lags=20):
    """Fraction of sample autocorrelations ρ̂(l) = Σ_k e_k e_{k+l} / Σ_k e_k², l = 1..n_lags,
    per run and channel of the innovations E (steps, runs, p), outside ±1.96/√K; a white
    sequence exceeds in ~5 % of the cases."""
    nu = E - E.mean(axis=0)
    den = np.sum(nu * nu, axis=0)
    rho = np.array([np.sum(nu[lag:] * nu[:-lag], axis=0) / den for lag in range(1, n_lags + 1)])
    return float(np.mean(np.abs(rho) > 1.96 / math.sqrt(E.shape[0])))


def _fraction_inside(avg, lo, hi):
    return float(np.mean((avg >= lo) & (avg <= hi)))


# ---------------------------------------------------------------------------- sensor model
def test_output_matrix_picks_the_named_components():
    C = output_matrix(["theta_l", "i_m", "d"])
    z = np.arange(1.0, 7.0)  # [i_m, θ_m, ω_m, θ_l, ω_l, d] = 1..6
    np.testing.assert_array_equal(C @ z, [4.0, 1.0, 6.0])
    assert output_matrix().shape == (3, 6)
    np.testing.assert_array_equal(output_matrix(ALL6), np.eye(6))
    assert DEFAULT_SENSORS == ("i_m", "theta_l", "d")


@pytest.mark.parametrize(
    "bad, match",
    [(["i_m", "speed"], r"unknown sensor name\(s\) \['speed'\].*accepted: \['i_m', 'theta_m'"),
     ([], "at least one"), (["d", "d"], "repeat"), (3, "sequence of names")],
)
def test_output_matrix_rejects_bad_names(bad, match):
    with pytest.raises(ValueError, match=match):
        output_matrix(bad)


def test_sensor_model_noise_and_defaults():
    sm = SensorModel()
    np.testing.assert_allclose(np.diag(sm.V), [0.01**2, (2 * math.pi / 4096) ** 2 / 12, 0.1**2])
    assert DEFAULT_SENSOR_STD["omega_m"] == pytest.approx(math.sqrt(2) * 2 * math.pi / 4096 / math.sqrt(12) / 0.01)
    sm2 = SensorModel(("i_m", "d"), std={"d": 0.5})
    np.testing.assert_allclose(np.diag(sm2.V), [1e-4, 0.25])
    sm3 = SensorModel(("i_m", "d"), std=[0.1, 0.2])
    np.testing.assert_allclose(sm3.std, (0.1, 0.2))
    rng = np.random.default_rng(0)
    y = sm.measure(np.zeros((20000, 6)), rng)
    np.testing.assert_allclose(y.std(axis=0), sm.std, rtol=0.03)
    for kwargs, match in [({"std": {"theta_m": 1.0}}, "not among the sensors"), ({"std": [1.0]}, "3 values"),
                          ({"std": {"d": 0.0}}, r"std\['d'\] must be a positive"), ({"std": {"d": float("nan")}}, "finite")]:
        with pytest.raises(ValueError, match=match):
            SensorModel(**kwargs)


def test_noise_model_covariance(model):
    nm = NoiseModel(sigma_w=0.02, sigma_d=1e-3)
    B = np.array(model.B)
    expected = 0.02**2 * B @ B.T
    expected[5, 5] += 1e-6
    np.testing.assert_allclose(nm.W(model), expected, rtol=1e-14, atol=1e-20)
    assert NoiseModel().sigma_w == 1e-2 and NoiseModel().sigma_d == 1e-4
    for bad in ({"sigma_w": -1.0}, {"sigma_d": float("inf")}, {"sigma_w": True}):
        with pytest.raises(ValueError, match="sigma_"):
            NoiseModel(**bad)


# ---------------------------------------------------------------------------- detectability
def test_paper_outputs_are_not_detectable(model):
    """y = [i_m, θ_l]: d is unobservable (python-control's observability matrix has rank 5 and
    annihilates e_d) and its mode is unstable, λ = e^{T0·Ts} = 1 + 1e-5: not detectable."""
    C = output_matrix(["i_m", "theta_l"])
    O = control.obsv(np.array(model.A), C)
    assert np.linalg.matrix_rank(O) == 5
    np.testing.assert_allclose(O[:, 5], 0.0, atol=0.0)
    bad = undetectable_modes(model.A, C)
    assert len(bad) == 1 and bad[0] == pytest.approx(math.exp(1e-3 * 0.01), abs=1e-12)
    assert not is_detectable(model.A, C)
    assert is_detectable(model.A, output_matrix(DEFAULT_SENSORS))
    assert is_detectable(model.A, output_matrix(["d"]))  # the plant part is Schur stable
    assert is_detectable(model.A1, output_matrix(["i_m", "theta_l"])[:, :5])
    stable = EMAModel(EMAParameters(T0=-1e-3))  # a stable thermal mode is detectable unobserved
    assert np.linalg.matrix_rank(control.obsv(np.array(stable.A), C)) == 5
    assert is_detectable(stable.A, C)


def test_undetectable_steady_filter_raises_naming_the_sensors(model):
    with pytest.raises(NotDetectableError, match=r"sensors \['i_m', 'theta_l'\].*1\.00001") as exc:
        KalmanFilter(model, ["i_m", "theta_l"], kind="steady", structure="augmented")
    assert isinstance(exc.value, ValueError)
    assert exc.value.sensors == ("i_m", "theta_l") and len(exc.value.modes) == 1
    with pytest.raises(NotDetectableError, match="not detectable"):
        steady_state_kalman(model.A, output_matrix(["theta_l"]), NoiseModel().W(model), np.eye(1))
    # What does exist: the time-varying 6-state filter, the 5-state filter, or a stable thermal mode.
    assert KalmanFilter(model, ["i_m", "theta_l"], kind="time_varying", structure="augmented").steady is None
    assert KalmanFilter(model, ["i_m", "theta_l"]).structure == "plant"
    KalmanFilter(EMAModel(EMAParameters(T0=-1e-3)), ["i_m", "theta_l"], structure="augmented")


def test_bad_arguments(model):
    for kwargs, match in [({"kind": "fast"}, "kind must be one of"), ({"structure": "x"}, "structure must be one of"),
                          ({"structure": "plant"}, "cannot use the 'd' sensor"), ({"noise": 1.0}, "NoiseModel"),
                          ({"P0": np.eye(5)}, "6x6"), ({"P0": -np.eye(6)}, "semidefinite"),
                          ({"sensors": ["x"]}, "accepted")]:
        with pytest.raises(ValueError, match=match):
            KalmanFilter(model, **kwargs)
    with pytest.raises(ValueError, match="EMAModel"):
        KalmanFilter("model")
    with pytest.raises(ValueError, match="A2 = 0"):
        KalmanFilter(EMAModel(A2c=[0, 0, 0, 0, 1e-3]), ["i_m", "theta_l"], structure="plant")
    kf = KalmanFilter(model)
    with pytest.raises(RuntimeError, match="reset"):
        kf.update(np.zeros(3))
    kf.reset(np.zeros(6), 2)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        kf.update(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        kf.update(np.full((2, 3), np.nan))
    kf.update(np.zeros((2, 3)))
    with pytest.raises(RuntimeError, match="already called"):
        kf.update(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="u must"):
        kf.predict(np.zeros(3))
    with pytest.raises(ValueError, match="n_rows"):
        kf.reset(np.zeros((3, 6)), 2)


# ---------------------------------------------------------------------------- gains
@pytest.mark.parametrize(
    "sensors", [DEFAULT_SENSORS, ALL6, ("theta_l", "d"), ("i_m", "d"), ("theta_m", "omega_l", "d")]
)
def test_steady_gain_equals_dlqe(model, sensors):
    """dlqe's L is the predictor gain A M_∞ and its P the a-priori covariance P_∞."""
    nm = NoiseModel()
    kf = KalmanFilter(model, sensors, nm)
    L, P, E = control.dlqe(np.array(model.A), nm.G(model), output_matrix(sensors), nm.Qw, kf.V)
    ss = kf.steady
    np.testing.assert_allclose(ss.L, L, rtol=0, atol=1e-7 * np.abs(L).max())
    np.testing.assert_allclose(ss.P_prior, P, rtol=0, atol=1e-7 * np.abs(P).max())
    np.testing.assert_allclose(np.array(model.A) @ kf.steady_gain, L, rtol=0, atol=1e-7 * np.abs(L).max())
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.A - ss.L @ kf.C)), np.sort_complex(E), atol=1e-8)
    assert ss.spectral_radius < 1.0


def test_plant_part_gain_equals_dlqe(model):
    nm = NoiseModel()
    kf = KalmanFilter(model, ["i_m", "theta_l"], nm)
    G = nm.G(model)[:5, :1]
    L, P, _ = control.dlqe(np.array(model.A1), G, output_matrix(["i_m", "theta_l"])[:, :5], nm.Qw[:1, :1], kf.V)
    np.testing.assert_allclose(kf.steady.L, L, rtol=0, atol=1e-7 * np.abs(L).max())
    np.testing.assert_allclose(kf.steady.P_prior, P, rtol=0, atol=1e-7 * np.abs(P).max())
    np.testing.assert_array_equal(kf.steady_gain[5], 0.0)


def test_time_varying_gain_converges_to_steady(model):
    P0 = np.diag(np.square([0.5, 0.05, 1.0, 0.05, 1.0, 2.0]))
    kf = KalmanFilter(model, kind="time_varying", P0=P0)
    seq = kf.covariance_sequence(20000)
    M_inf = kf.steady.M
    err = np.abs(seq.M - M_inf).max(axis=(1, 2)) / np.abs(M_inf).max()
    assert err[0] > 1e-1  # starts far away (the check can fail) ...
    assert err[-1] < 1e-8  # ... and converges (d channel: time constant ~1000 samples)
    np.testing.assert_allclose(seq.P_prior[-1], kf.steady.P_prior, rtol=0, atol=1e-8 * np.abs(kf.steady.P_prior).max())


# ---------------------------------------------------------------------------- exact reference
def _conditional_reference(model, kf, mu0, u, y):
    """E[z_k | y_0..y_k] and Cov by conditioning the stacked Gaussian (z_0, w, w_d, v)."""
    A, B = np.array(model.A), np.array(model.B)
    C, V, P0 = output_matrix(kf.sensors), kf.V, kf.P0
    K1 = y.shape[0]
    nxi = 6 + 2 * (K1 - 1)  # z_0, w_0..w_{K-2}, wd_0..wd_{K-2} (v handled separately)
    cov_xi = scipy.linalg.block_diag(P0, np.eye(K1 - 1) * kf.noise.sigma_w**2, np.eye(K1 - 1) * kf.noise.sigma_d**2)
    T = np.zeros((K1, 6, nxi))  # z_k = T_k ξ + c_k
    c = np.zeros((K1, 6))
    T[0, :, :6] = np.eye(6)
    c[0] = mu0
    for k in range(K1 - 1):
        T[k + 1] = A @ T[k]
        T[k + 1, :, 6 + k] += B[:, 0]
        T[k + 1, 5, 6 + K1 - 1 + k] += 1.0
        c[k + 1] = A @ c[k] + B[:, 0] * u[k]
    means, covs = [], []
    for k in range(K1):
        Ty = np.concatenate([C @ T[j] for j in range(k + 1)])
        Syy = Ty @ cov_xi @ Ty.T + np.kron(np.eye(k + 1), V)
        Szy = T[k] @ cov_xi @ Ty.T
        resid = y[: k + 1].reshape(-1) - np.concatenate([C @ c[j] for j in range(k + 1)])
        G = np.linalg.solve(Syy, Szy.T).T
        means.append(c[k] + G @ resid)
        covs.append(T[k] @ cov_xi @ T[k].T - G @ Szy.T)
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("sensors", [DEFAULT_SENSORS, ("i_m", "theta_l"), ALL6])
def test_time_varying_filter_is_the_conditional_mean(model, sensors):
    rng = np.random.default_rng(1)
    P0 = np.diag(np.square([0.2, 0.02, 0.5, 0.02, 0.5, 1.0]))
    kf = KalmanFilter(model, sensors, kind="time_varying", structure="augmented", P0=P0)
    K1 = 8
    mu0 = rng.standard_normal(6) * 0.1
    u = rng.standard_normal(K1) * 0.5
    y = rng.standard_normal((K1, len(sensors))) * 0.01
    ref_mean, ref_cov = _conditional_reference(model, kf, mu0, u, y)
    kf.reset(mu0, 1)
    for k in range(K1):
        zh = kf.update(y[k])
        scale = np.abs(ref_mean[k]).max()
        np.testing.assert_allclose(zh, ref_mean[k], rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(kf.P, ref_cov[k], rtol=0, atol=1e-8 * np.abs(ref_cov[k]).max())
        kf.predict(u[k])
    if "d" not in sensors:  # the plant structure's x-part is the same conditional mean of x
        kp = KalmanFilter(model, sensors, kind="time_varying", structure="plant", P0=P0)
        kp.reset(mu0, 1)
        for k in range(K1):
            zh = kp.update(y[k])
            np.testing.assert_allclose(zh[:5], ref_mean[k][:5], rtol=0, atol=1e-8 * np.abs(ref_mean[k]).max())
            np.testing.assert_allclose(kp.P[:5, :5], ref_cov[k][:5, :5], rtol=0, atol=1e-8 * np.abs(ref_cov[k]).max())
            assert kp.P[5, 5] >= ref_cov[k][5, 5] * (1 - 1e-9)  # open-loop d is no better than optimal
            kp.predict(u[k])


def test_rows_are_independent_episodes(model):
    kf = KalmanFilter(model, kind="time_varying", P0=np.eye(6) * 1e-2)
    rng = np.random.default_rng(2)
    mu = rng.standard_normal((3, 6))
    ys = rng.standard_normal((5, 3, 3))
    us = rng.standard_normal((5, 3))
    kf.reset(mu)
    batched = []
    for k in range(5):
        batched.append(kf.update(ys[k]))
        kf.predict(us[k])
    for r in range(3):
        kf.reset(mu[r])
        for k in range(5):
            np.testing.assert_allclose(kf.update(ys[k, r]), batched[k][r], rtol=0, atol=1e-11 * np.abs(batched[k]).max())
            kf.predict(us[k, r])


# ---------------------------------------------------------------------------- Monte Carlo
def _assert_in_chi2_bands(Z, Zh, Pp, NIS, n_runs):
    """NEES (averaged over runs) inside the χ²(6) band and NIS inside the χ²(3) band at ≥ 90 % of
    the steps; returns both series."""
    nees = _nees(Z, Zh, Pp).mean(axis=1)
    nis = NIS.mean(axis=1)
    lo6, hi6 = _chi2_band(6, n_runs)
    lo3, hi3 = _chi2_band(3, n_runs)
    assert _fraction_inside(nees, lo6, hi6) >= 0.90
    assert _fraction_inside(nis, lo3, hi3) >= 0.90
    return nees, nis


def test_steady_filter_is_consistent(model):
    """Stationary start (z_0 ~ N(0, P_∞), prior mean 0): NEES ~ χ²(6), NIS ~ χ²(3) averaged over
    runs at each step, innovations white."""
    kf = KalmanFilter(model)
    n_runs, n_steps = 300, 300
    Z, Zh, Pp, E, NIS, S = _simulate(model, kf, n_runs, n_steps, seed=10)
    nees, nis = _assert_in_chi2_bands(Z, Zh, Pp, NIS, n_runs)
    assert abs(nees.mean() - 6) < 0.1 and abs(nis.mean() - 3) < 0.05
    exceed = _whiteness_exceedance(E[:, :40])
    assert exceed <= 0.08, exceed  # ~5 % expected (40 runs x 3 channels x 20 lags: 5 % ± 0.6 %)


def test_time_varying_filter_is_consistent_from_a_wide_prior(model):
    P0 = np.diag(np.square([0.2, 0.02, 0.5, 0.02, 0.5, 1.0]))
    kf = KalmanFilter(model, kind="time_varying", P0=P0)
    n_runs, n_steps = 300, 200
    Z, Zh, Pp, E, NIS, S = _simulate(model, kf, n_runs, n_steps, seed=11, z0_mean=np.full(6, 0.1))
    _assert_in_chi2_bands(Z, Zh, Pp, NIS, n_runs)
    assert np.std(Z[-1, :, 5] - Zh[-1, :, 5]) < 0.05 * math.sqrt(P0[5, 5])  # d learnt from the sensor


def test_mis_specified_filter_fails_the_same_checks(model):
    """The checks have power: a filter that trusts its sensors 100x too much (V/100) or its
    model 100x too much (σ_w/10) is flagged by NEES/NIS and by the whiteness test."""
    truth = KalmanFilter(model)
    n_runs, n_steps = 300, 300
    lo6, hi6 = _chi2_band(6, n_runs)
    lo3, hi3 = _chi2_band(3, n_runs)
    for bad in (SensorModel(DEFAULT_SENSORS, std=[s / 10 for s in truth.sensor_model.std]), NoiseModel(sigma_w=1e-3)):
        sm = bad if isinstance(bad, SensorModel) else truth.sensor_model
        nm = bad if isinstance(bad, NoiseModel) else truth.noise
        kf = KalmanFilter(model, sm, nm, P0=truth.P0)
        # simulate the true noise, filter with the wrong one
        rng = np.random.default_rng(12)
        A, B, C = np.array(model.A), np.array(model.B), truth.C
        z = rng.standard_normal((n_runs, 6)) @ _psd_sqrt(truth.P0).T
        kf.reset(np.zeros(6), n_runs)
        nis, es = [], []
        for _ in range(n_steps):
            y = z @ C.T + rng.standard_normal((n_runs, 3)) * np.array(truth.sensor_model.std)
            kf.update(y)
            nis.append(kf.nis().mean())
            es.append(kf.innovation)
            kf.predict(np.zeros(n_runs))
            z = z @ A.T + np.outer(rng.standard_normal(n_runs) * truth.noise.sigma_w, B[:, 0])
            z[:, 5] += rng.standard_normal(n_runs) * truth.noise.sigma_d
        nis = np.array(nis)
        assert _fraction_inside(nis, lo3, hi3) < 0.5
        if isinstance(bad, NoiseModel):  # a sluggish filter leaves coloured innovations
            assert _whiteness_exceedance(np.array(es)[:, :40]) > 0.2


def test_plant_structure_reports_a_growing_drift(model):
    """Without a temperature sensor: 5-state filter + open-loop d. The reported d variance grows
    and matches the Monte Carlo variance of d − d̂ (T0 > 0: unbounded)."""
    kf = KalmanFilter(model, ["i_m", "theta_l"])
    assert kf.structure == "plant" and kf.kind == "steady"
    seq = kf.covariance_sequence(3000)
    drift = seq.drift_std
    assert drift[0] == 0.0 and np.all(np.diff(drift) > 0)
    assert drift[-1] > 50 * drift[1]
    n_runs, n_steps = 1000, 400
    u_fn = lambda k, zh: 0.5 * np.sin(0.05 * k) * np.ones(zh.shape[0])  # noqa: E731
    Z, Zh, Pp, *_ = _simulate(model, kf, n_runs, n_steps, seed=13, u_fn=u_fn)
    for k in (50, 200, n_steps - 1):
        err = Z[k, :, 5] - Zh[k, :, 5]
        ratio = err.var() / Pp[k, 5, 5]
        lo = scipy.stats.chi2.ppf(0.001, n_runs) / n_runs
        hi = scipy.stats.chi2.ppf(0.999, n_runs) / n_runs
        assert lo < ratio < hi, (k, ratio)
        assert abs(err.mean()) < 4 * math.sqrt(Pp[k, 5, 5] / n_runs)
    nees = _nees(Z[:, :, :5], Zh[:, :, :5], Pp[:, :5, :5]).mean(axis=1)
    lo5, hi5 = _chi2_band(5, n_runs)
    assert _fraction_inside(nees, lo5, hi5) >= 0.9
    # Without noise on d the drift still grows, from the current estimate through A3 and B2 w.
    kf0 = KalmanFilter(model, ["i_m", "theta_l"], NoiseModel(sigma_d=0.0))
    d0 = kf0.covariance_sequence(3000).drift_std
    assert np.all(np.diff(d0[10:]) > 0) and d0[-1] > 3 * d0[100]
    # The 6-state time-varying filter is the optimal one here: no larger d variance.
    kt = KalmanFilter(model, ["i_m", "theta_l"], kind="time_varying", structure="augmented", P0=kf.P0)
    dt_ = kt.covariance_sequence(3000).drift_std
    assert np.all(dt_ <= drift * (1 + 1e-9)) and dt_[-1] > 0.9 * drift[-1]


def test_abs_thermal_model_propagates_d_through_the_quadrature(model):
    """thermal_model="abs": d̂ follows d from the estimated current via the model's quadrature
    (|i| heats whatever its sign); the error stays within the reported drift. A filter built on
    the linear model would cool the winding on negative current."""
    m_abs = EMAModel(thermal_model="abs")
    kf = KalmanFilter(m_abs, ["i_m", "theta_l"])
    rng = np.random.default_rng(4)
    n_runs, n_steps = 200, 300
    z = np.zeros((n_runs, 6))
    kf.reset(np.zeros(6), n_runs)
    sv = np.array(kf.sensor_model.std)
    ys, us = [], []
    for k in range(n_steps):
        y = z @ kf.C.T + rng.standard_normal((n_runs, 2)) * sv
        kf.update(y)
        u = 2.0 * np.sign(np.sin(0.1 * k)) * np.ones(n_runs)  # a square wave: current of both signs
        kf.predict(u)
        ys.append(y)
        us.append(u)
        w = rng.standard_normal(n_runs) * kf.noise.sigma_w
        z = m_abs.step(z, u + w)
        z[:, 5] += rng.standard_normal(n_runs) * kf.noise.sigma_d
    err = z[:, 5] - kf.estimate[:, 5]
    assert z[:, 5].mean() > 0.05  # the winding heated
    assert abs(err.mean()) < 0.1 * kf.drift_std
    assert 0.7 < err.std() / kf.drift_std < 1.3
    # The same filter on the linear thermal model, fed the same data, believes the winding cooled.
    lin = KalmanFilter(model, ["i_m", "theta_l"])
    lin.reset(np.zeros(6), n_runs)
    for y, u in zip(ys, us):
        lin.update(y)
        lin.predict(u)
    assert (z[:, 5] - lin.estimate[:, 5]).mean() > 0.5 * z[:, 5].mean()


