"""The cost of docs/model.md §2 written on the augmented state ``z = [x; d]`` of the simulated model.

With ``Δd_k = E z_k + B2 u_k`` (``E = [A3, A4 − I]``, :attr:`ema_env.EMAModel.E`), the stage
utility (25) and the terminal term become

    U_k = zᵀ Qz z + 2 zᵀ Nzu u + uᵀ Ru u − 2 q_kᵀ z + ρ_k
    Φ_N = zᵀ P_N z − 2 v_Nᵀ z + c_N

with ``Qz = CyᵀQCy + EᵀQ1E``, ``Nzu = EᵀQ1B2``, ``Ru = R + B2ᵀQ1B2``, ``P_N = CyᵀS̄_N Cy + EᵀP̄_N E``,
``q_k = CyᵀQ r_k``, ``ρ_k = r_kᵀQ r_k``, ``v_N = CyᵀS̄_N r_N``, ``c_N = r_NᵀS̄_N r_N``.
``Cy = C = [C1, 0]`` for ``task="track"`` and ``Cy = [I5, 0]`` (reference zero) for
``task="regulate"``. This is the only place where these matrices are formed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ema_env.cost import CostWeights
from ema_env.model import EMAModel

__all__ = ["AugmentedLQ", "augmented_lq", "plant_lq", "tracking_terms"]


@dataclass(frozen=True, eq=False)
class AugmentedLQ:
    """Matrices of the exact problem (shapes for the EMA: n = 6, m = 1, p = 1 or 5)."""

    A: np.ndarray  # (n, n)
    B: np.ndarray  # (n, m)
    Qz: np.ndarray  # (n, n)
    Nzu: np.ndarray  # (n, m)
    Ru: np.ndarray  # (m, m)
    P_N: np.ndarray  # (n, n)
    Cy: np.ndarray  # (p, n)
    Qy: np.ndarray  # (p, p)
    Sy_N: np.ndarray  # (p, p)
    task: str


def augmented_lq(model: EMAModel, weights: CostWeights) -> AugmentedLQ:
    """Form the exact problem's matrices from the model and the weights (module docstring)."""
    E, B2 = model.E, model.B2
    if weights.task == "track":
        Cy = model.C
    else:
        Cy = np.hstack([np.eye(5), np.zeros((5, 1))])
    Q, S_N = weights.Q, weights.S_N
    Q1, P_bar = weights.Q1, weights.P_N
    Qz = Cy.T @ Q @ Cy + E.T @ Q1 @ E
    Nzu = E.T @ Q1 @ B2
    Ru = weights.R + B2.T @ Q1 @ B2
    P_N = Cy.T @ S_N @ Cy + E.T @ P_bar @ E
    sym = lambda M: 0.5 * (M + M.T)  # noqa: E731
    return AugmentedLQ(
        A=np.array(model.A), B=np.array(model.B), Qz=sym(Qz), Nzu=Nzu, Ru=sym(Ru), P_N=sym(P_N),
        Cy=np.array(Cy), Qy=np.array(Q), Sy_N=np.array(S_N), task=weights.task,
    )


def tracking_terms(lq: AugmentedLQ, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Linear and constant terms of the tracking cost for references ``r_0 … r_N``.

    Args:
        r: shape (N + 1,) or (N + 1, p); ignored (zero) for the regulator.

    Returns:
        ``q`` (N, n) with ``q_k = CyᵀQ r_k``, ``rho`` (N,) with ``ρ_k = r_kᵀQ r_k``,
        ``v_N = CyᵀS̄_N r_N`` (n,), ``c_N = r_NᵀS̄_N r_N``.
    """
    r = np.asarray(r, dtype=np.float64)
    p = lq.Cy.shape[0]
    R2 = r.reshape(r.shape[0], -1)
    if lq.task == "regulate" or R2.shape[1] != p:
        if lq.task == "regulate":
            R2 = np.zeros((r.shape[0], p))
        else:
            raise ValueError(f"reference must have shape (N + 1,) or (N + 1, {p}), got {r.shape}")
    N = R2.shape[0] - 1
    QR = R2 @ lq.Qy  # (N+1, p): rows r_kᵀ Q
    q = QR[:N] @ lq.Cy  # (N, n)
    rho = np.einsum("kp,kp->k", QR[:N], R2[:N])
    SR = lq.Sy_N @ R2[N]
    v_N = lq.Cy.T @ SR
    c_N = float(R2[N] @ SR)
    return np.ascontiguousarray(q), rho, v_N, c_N


def plant_lq(model: EMAModel, weights: CostWeights) -> AugmentedLQ:
    """The degradation-blind problem on the plant state ``x`` alone (``A1, B1``; no ``Q1``).

    Used by the classical tracker: its gains on ``d`` are zero by construction.
    """
    Cy = model.C1 if weights.task == "track" else np.eye(5)
    Q, S_N = weights.Q, weights.S_N
    return AugmentedLQ(
        A=np.array(model.A1), B=np.array(model.B1), Qz=Cy.T @ Q @ Cy, Nzu=np.zeros((5, 1)),
        Ru=np.array(weights.R), P_N=Cy.T @ S_N @ Cy, Cy=np.array(Cy), Qy=np.array(Q),
        Sy_N=np.array(S_N), task=weights.task,
    )
