"""The paper's model and cost written out by the tests, independently of ``ema_env``.

Everything here comes from the paper (eqs. (4), (25), (40)-(43), Table 1) and docs/model.md (row 1 of
A1 uses the back-emf K_e where the paper prints K_c; A3c = [R0, 0, 0, 0, 0], A4c = T0; ZOH of the
augmented system at Ts). Discretisation is delegated to ``scipy.signal.cont2discrete``, the
continuous-time simulation to ``scipy.integrate.solve_ivp``; nothing is read from ``ema_env``.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

#: Table 1 of the paper, typed in from the table.
TABLE1 = {
    "b_l": 2.5e-1,
    "b_m": 1e-4,
    "K_cs": 1e5,
    "K_e": 1.1e-1,
    "K_l": 2e-3,
    "K_p1": 1.0,
    "K_p2": 1.0,
    "K_t": 1.01,
    "J_l": 2e-3,
    "J_m": 2.1e-3,
    "L_tt": 3e-4,
    "R_tt": 1.6e-1,
    "N_cl": 1.0,
    "N_cm": 1.0,
}
#: Eq. (43): R0 = 2.4e-1, T0 = 1e-3 (the printed sign).
THERMAL = {"R0": 2.4e-1, "T0": 1e-3}
PAPER_DEFAULTS = {**TABLE1, **THERMAL}
TS = 0.01  # Section 4.2: ZOH at Ts = 0.01 s


def params(**overrides: float) -> dict[str, float]:
    """The paper's constants with some of them overridden (a plain dict)."""
    out = dict(PAPER_DEFAULTS)
    out.update(overrides)
    return out


def A1c(p: dict[str, float]) -> np.ndarray:
    """Eq. (40), with K_e in row 1."""
    R_tt, L_tt, K_p1, K_p2, K_e = p["R_tt"], p["L_tt"], p["K_p1"], p["K_p2"], p["K_e"]
    K_t, J_m, J_l, K_cs, b_m, b_l, K_l = p["K_t"], p["J_m"], p["J_l"], p["K_cs"], p["b_m"], p["b_l"], p["K_l"]
    N_cl, N_cm = p["N_cl"], p["N_cm"]
    return np.array(
        [
            [-R_tt / L_tt, -K_p1 * K_p2 / L_tt, -(K_p1 + K_e) / L_tt, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [K_t / J_m, -K_cs / (J_m * N_cm**2), -b_m / J_m, K_cs * N_cl / (J_m * N_cm), 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [0.0, K_cs * N_cl / (J_l * N_cm), 0.0, -(K_l + K_cs * N_cl**2) / J_l, -b_l / J_l],
        ]
    )


def B1c(p: dict[str, float]) -> np.ndarray:
    """Eq. (41)."""
    return np.array([[p["K_p1"] * p["K_p2"] * p["N_cm"] / (p["L_tt"] * p["N_cl"])], [0.0], [0.0], [0.0], [0.0]])


def A3c(p: dict[str, float]) -> np.ndarray:
    """Linear thermal model ḋ = R0 i_m + T0 d: the i_m coefficient."""
    return np.array([[p["R0"], 0.0, 0.0, 0.0, 0.0]])


def A4c(p: dict[str, float]) -> np.ndarray:
    return np.array([[p["T0"]]])


def augmented(p: dict[str, float], A2c=None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous augmented ``(Ac, Bc)`` of ``z = [x; d]``."""
    a2 = np.zeros((5, 1)) if A2c is None else np.asarray(A2c, dtype=float).reshape(5, 1)
    Ac = np.block([[A1c(p), a2], [A3c(p), A4c(p)]])
    Bc = np.vstack([B1c(p), [[0.0]]])
    return Ac, Bc


def zoh(p: dict[str, float], dt: float = TS, A2c=None) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of the augmented system by ``scipy.signal.cont2discrete``: ``(Ad (6×6), Bd (6×1))``."""
    Ac, Bc = augmented(p, A2c)
    Ad, Bd, _, _, _ = scipy.signal.cont2discrete((Ac, Bc, np.zeros((1, 6)), np.zeros((1, 1))), dt, method="zoh")
    return Ad, Bd


def rhs(p: dict[str, float], u: float, thermal: str = "linear", A2c=None):
    """The continuous equations, component by component, with the input ``u`` held."""
    R_tt, L_tt, K_p1, K_p2, K_e = p["R_tt"], p["L_tt"], p["K_p1"], p["K_p2"], p["K_e"]
    K_t, J_m, J_l, K_cs, b_m, b_l, K_l = p["K_t"], p["J_m"], p["J_l"], p["K_cs"], p["b_m"], p["b_l"], p["K_l"]
    N_cl, N_cm, R0, T0 = p["N_cl"], p["N_cm"], p["R0"], p["T0"]
    a2 = np.zeros(5) if A2c is None else np.asarray(A2c, dtype=float).ravel()
    g = abs if thermal == "abs" else (lambda i: i)

    def f(t, z):
        i, th_m, w_m, th_l, w_l, d = z
        return [
            (-R_tt * i - K_p1 * K_p2 * th_m - (K_p1 + K_e) * w_m + K_p1 * K_p2 * N_cm / N_cl * u) / L_tt + a2[0] * d,
            w_m + a2[1] * d,
            (K_t * i - K_cs / N_cm**2 * th_m - b_m * w_m + K_cs * N_cl / N_cm * th_l) / J_m + a2[2] * d,
            w_l + a2[3] * d,
            (K_cs * N_cl / N_cm * th_m - (K_l + K_cs * N_cl**2) * th_l - b_l * w_l) / J_l + a2[4] * d,
            R0 * g(i) + T0 * d,
        ]

    return f


def utility_track(z, z_next, u, r, Q, R, Q1) -> float:
    """Eq. (25) stage term with 1×1 weights: Q(θ_l − r)² + R u² + Q1 (d_{k+1} − d_k)²."""
    return Q * (z[3] - r) ** 2 + R * u**2 + Q1 * (z_next[5] - z[5]) ** 2


def utility_regulate(z, z_next, u, Q, R, Q1) -> float:
    """Eq. (4): xᵀ Q x + R u² + Q1 Δd² with Q 5×5."""
    x = np.asarray(z[:5])
    return float(x @ Q @ x) + R * u**2 + Q1 * (z_next[5] - z[5]) ** 2
