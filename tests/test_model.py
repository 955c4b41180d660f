"""The EMA + winding model against the paper's equations, scipy's ZOH and scipy's ODE solver."""

from __future__ import annotations

import dataclasses

import numpy as np
import paper_model as pm
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ema_env import EMAModel, EMAParameters

OVERRIDES = [
    {},
    {"R_tt": 0.2, "K_cs": 5e4},
    {"K_e": 0.3, "N_cl": 2.0, "N_cm": 1.5, "b_l": 0.1, "T0": -2e-3, "R0": 0.5},
    {"J_m": 4e-3, "J_l": 1e-3, "L_tt": 6e-4, "K_t": 0.7, "K_p1": 1.3, "K_p2": 0.8, "K_l": 0.05, "b_m": 1e-3},
]
A2C = np.array([1e-3, 0.0, -2e-2, 0.0, 5e-3])


def _ids(ov):
    return ",".join(f"{k}={v}" for k, v in ov.items()) or "paper"


def _close(actual, desired, rtol=1e-9):
    """Element-wise relative agreement, with an absolute floor at rtol × the largest entry."""
    desired = np.asarray(desired, dtype=float)
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * max(np.abs(desired).max(), 1e-300))


# --------------------------------------------------------------------------- parameters
def test_default_parameters_are_table1_and_eq43():
    p = EMAParameters()
    assert {f.name for f in dataclasses.fields(p)} == set(pm.PAPER_DEFAULTS)
    for name, value in pm.PAPER_DEFAULTS.items():
        assert getattr(p, name) == value, name


def test_parameters_frozen_and_replace():
    p = EMAParameters()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.R_tt = 1.0  # type: ignore[misc]
    q = p.replace(R_tt=0.2)
    assert q.R_tt == 0.2 and p.R_tt == pm.TABLE1["R_tt"]


# --------------------------------------------------------------------------- continuous blocks
@pytest.mark.parametrize("ov", OVERRIDES, ids=_ids)
def test_continuous_blocks_match_eq40_43(make_env, ov):
    p = pm.params(**ov)
    Ac, Bc = pm.augmented(p)
    for m in (EMAModel(EMAParameters(**ov)), make_env(**ov).unwrapped.model):
        _close(m.A1c, pm.A1c(p), rtol=1e-14)
        _close(m.B1c, pm.B1c(p), rtol=1e-14)
        _close(m.A3c, pm.A3c(p), rtol=1e-14)
        _close(m.A4c, pm.A4c(p), rtol=1e-14)
        np.testing.assert_array_equal(m.A2c, np.zeros((5, 1)))
        _close(m.Ac, Ac, rtol=1e-14)
        _close(m.Bc, Bc, rtol=1e-14)
        assert m.Ac.shape == (6, 6) and m.Bc.shape == (6, 1)


def test_back_emf_enters_row_1():
    """Row 1 of A1 uses K_e (docs/model.md §1): changing K_e moves exactly A1c[0, 2] by -ΔK_e / L_tt."""
    a = EMAModel(EMAParameters()).A1c
    b = EMAModel(EMAParameters(K_e=0.61)).A1c
    diff = b - a
    expected = np.zeros((5, 5))
    expected[0, 2] = -(0.61 - pm.TABLE1["K_e"]) / pm.TABLE1["L_tt"]
    np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-9)


# --------------------------------------------------------------------------- ZOH
def _check_zoh(m: EMAModel, p, dt, A2c=None):
    Ad, Bd = pm.zoh(p, dt, A2c)
    _close(m.A, Ad)
    _close(m.B, Bd)
    _close(m.A1, Ad[:5, :5])
    _close(m.A2, Ad[:5, 5:])
    _close(m.A3, Ad[5:, :5])
    _close(m.A4, Ad[5:, 5:])
    _close(m.B1, Bd[:5])
    _close(m.B2, Bd[5:])
    assert m.dt == dt
    c1 = np.array([[0.0, 0.0, 0.0, 1.0, 0.0]])  # eq. (42)
    np.testing.assert_array_equal(m.C1, c1)
    np.testing.assert_array_equal(m.C, np.hstack([c1, [[0.0]]]))
    # Δd_k = d_{k+1} - d_k = A3 x + (A4 - 1) d + B2 u  (eq. (5) plus the input term)
    _close(m.E, np.hstack([Ad[5:, :5], Ad[5:, 5:] - 1.0]))


@pytest.mark.parametrize("dt", [0.01, 0.002])
@pytest.mark.parametrize("ov", OVERRIDES, ids=_ids)
def test_zoh_matches_cont2discrete(make_env, ov, dt):
    p = pm.params(**ov)
    _check_zoh(EMAModel(EMAParameters(**ov), dt=dt), p, dt)
    _check_zoh(make_env(dt=dt, **ov).unwrapped.model, p, dt)


_FACTOR = st.floats(0.5, 2.0)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(
    factors=st.fixed_dictionaries(
        {k: _FACTOR for k in ("R_tt", "L_tt", "K_cs", "K_e", "K_t", "J_m", "J_l", "b_l", "b_m", "N_cl", "N_cm", "R0")}
    ),
    T0=st.floats(-3e-3, 3e-3),
    dt=st.sampled_from([0.01, 0.005, 0.02]),
)
def test_zoh_random_parameters(factors, T0, dt):
    ov = {k: f * pm.PAPER_DEFAULTS[k] for k, f in factors.items()}
    ov["T0"] = T0
    p = pm.params(**ov)
    m = EMAModel(EMAParameters(**ov), dt=dt)
    _close(m.A1c, pm.A1c(p), rtol=1e-14)
    _close(m.B1c, pm.B1c(p), rtol=1e-14)
    _check_zoh(m, p, dt)


def test_block_structure_without_A2c():
    """With A2c = 0 the augmented matrix is block lower-triangular, so ZOH keeps that structure."""
    p = pm.params()
    m = EMAModel()
    np.testing.assert_array_equal(m.A2, np.zeros((5, 1)))
    assert m.A4[0, 0] == pytest.approx(np.exp(p["T0"] * pm.TS), rel=1e-13)
    # (A1, B1) is the ZOH of the plant (A1c, B1c) alone
    A1, B1, *_ = scipy.signal.cont2discrete(
        (pm.A1c(p), pm.B1c(p), np.zeros((1, 5)), np.zeros((1, 1))), pm.TS, method="zoh"
    )
    _close(m.A1, A1)
    _close(m.B1, B1)
    # docs/model.md §1: the input heats the winding within a sample, B2 != 0 (the paper's (3) drops it)
    assert abs(m.B2[0, 0]) > 1e-6


def test_nonzero_A2c(make_env):
    p = pm.params()
    Ac, Bc = pm.augmented(p, A2C)
    for m in (EMAModel(A2c=A2C), EMAModel(A2c=A2C.reshape(5, 1)), make_env(A2c=A2C).unwrapped.model):
        np.testing.assert_array_equal(m.A2c, A2C.reshape(5, 1))
        _close(m.Ac, Ac, rtol=1e-14)
        _check_zoh(m, p, pm.TS, A2C)
        assert np.abs(m.A2).max() > 0
    # and the environment simulates it
    env = make_env(A2c=A2C, episode_steps=5, reference="constant")
    _, info = env.reset(seed=0, options={"d0": 3.0})
    Ad, Bd = pm.zoh(p, pm.TS, A2C)
    z = info["state"]
    for a in (0.3, -0.7, 1.0):
        _, _, _, _, info = env.step(np.array([a], dtype=np.float32))
        _close(info["state"], Ad @ z + Bd[:, 0] * info["u"], rtol=1e-12)
        z = info["state"]


def test_batched_step_matches_zoh():
    p = pm.params(R_tt=0.2, K_cs=5e4)
    m = EMAModel(EMAParameters(R_tt=0.2, K_cs=5e4))
    Ad, Bd = pm.zoh(p)
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(7, 6))
    U = rng.normal(size=7) * 20
    out = m.step(Z, U)
    for i in range(7):
        _close(out[i], Ad @ Z[i] + Bd[:, 0] * U[i], rtol=1e-12)
    _close(m.step(Z[0], float(U[0])), Ad @ Z[0] + Bd[:, 0] * U[0], rtol=1e-12)


# --------------------------------------------------------------------------- ODE rollouts
def _rollout(make_env, ov, thermal, actions, x0, ivp_kwargs):
    p = pm.params(**ov)
    env = make_env(thermal_model=thermal, episode_steps=len(actions), reference="constant", **ov)
    _, info = env.reset(seed=0, options={"x0": x0})
    z_ivp = info["state"].copy()
    sim, ref, currents = [], [], []
    for a in actions:
        _, _, terminated, _, info = env.step(a)
        assert not terminated
        sol = solve_ivp(pm.rhs(p, info["u"], thermal), (0.0, pm.TS), z_ivp, method="DOP853", **ivp_kwargs)
        assert sol.success
        z_ivp = sol.y[:, -1]
        currents.append(sol.y[0])
        sim.append(info["state"])
        ref.append(z_ivp)
    return np.array(sim), np.array(ref), np.concatenate(currents)


@pytest.mark.parametrize("ov", OVERRIDES[:3], ids=_ids)
def test_linear_rollout_matches_solve_ivp(make_env, ov):
    rng = np.random.default_rng(11)
    actions = rng.uniform(-1.5, 1.5, size=(10, 1)).astype(np.float32)
    p = pm.params(**ov)
    n = p["N_cl"] * p["N_cm"]  # θ_m = N_cl N_cm θ_l: coupling spring unloaded (rows 3 and 5 of eq. (40))
    x0 = [2.0, n * 0.25, n * 1.0, 0.25, 1.0]
    sim, ref, _ = _rollout(make_env, ov, "linear", actions, x0, dict(rtol=1e-10, atol=1e-12))
    scale = np.abs(ref).max(axis=0)
    # the solver's own error at these tolerances is ~1e-9 of each component's range
    np.testing.assert_array_less(np.abs(sim - ref).max(axis=0), 1e-7 * scale)
    np.testing.assert_allclose(sim[:, 5], ref[:, 5], rtol=1e-7)


def test_abs_rollout_matches_solve_ivp(make_env):
    """thermal_model="abs": ḋ = R0 |i_m| + T0 d, docs/model.md §1: d to 1e-4 relative; plant part exact."""
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.0, 1.0, size=(6, 1)).astype(np.float32)
    x0 = [-3.0, 0.0, 0.0, 0.0, 0.0]
    sim, ref, currents = _rollout(
        make_env, {}, "abs", actions, x0, dict(rtol=1e-10, atol=1e-12, max_step=pm.TS / 2000)
    )
    # the current changes sign, so |i| differs from i (the test would not see a linear model)
    assert currents.min() < -1.0 and currents.max() > 1.0
    assert np.all(ref[:, 5] > 0)
    np.testing.assert_allclose(sim[:, 5], ref[:, 5], rtol=1e-4)
    scale = np.abs(ref[:, :5]).max(axis=0)
    np.testing.assert_array_less(np.abs(sim[:, :5] - ref[:, :5]).max(axis=0), 1e-7 * scale)
    # and the linear model's temperature would be far off on this run
    p = pm.params()
    Ad, Bd = pm.zoh(p)
    z = np.concatenate([x0, [0.0]])
    for a in actions:
        z = Ad @ z + Bd[:, 0] * 50.0 * float(np.clip(a[0], -1, 1))
    assert abs(z[5] - ref[-1, 5]) > 0.1 * abs(ref[-1, 5])


# --------------------------------------------------------------------------- analysis
def test_impulse_l1_gains_brute_force():
    p = pm.params()
    Ad, Bd = pm.zoh(p)
    A1, b = Ad[:5, :5], Bd[:5, 0].copy()
    total = np.abs(b)
    for _ in range(100_000):
        b = A1 @ b
        total += np.abs(b)
        if np.abs(b).max() < 1e-18 * total.max():
            break
    else:
        pytest.fail("impulse response did not decay")
    np.testing.assert_allclose(EMAModel().impulse_l1_gains(), total, rtol=1e-9)


def test_impulse_l1_gains_unstable_plant_raises():
    # negative damping is rejected by EMAParameters; an unstable plant needs K_cs = 0, K_l = 0 and
    # no damping: a free double integrator on the load side
    with pytest.raises(ValueError, match="Schur stable"):
        EMAModel(EMAParameters(K_cs=0.0, K_l=0.0, b_l=0.0)).impulse_l1_gains()
