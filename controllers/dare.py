"""A discrete algebraic Riccati equation solver that is never silently wrong.

``solve_dare`` solves, for the stabilising ``P = Pᵀ ⪰ 0``,

    P = Aᵀ P A − (Aᵀ P B + S)(R + Bᵀ P B)⁻¹(Bᵀ P A + Sᵀ) + Q,                          (DARE)

and returns the optimal gain ``K = (R + Bᵀ P B)⁻¹ (Bᵀ P A + Sᵀ)`` (``u = −K x`` minimises
``Σ xᵀQx + 2xᵀSu + uᵀRu`` subject to ``x_{k+1} = A x_k + B u_k``).

Why not just ``scipy.linalg.solve_discrete_are``: on the EMA model the degradation mode has
``|λ| ≈ 1 + 1e-5`` and a tiny weight, and there the generalized-Schur method returns, without
any error, a solution whose closed loop is unstable (``Q1 = 1e2``) or whose residual is poor.
So every candidate is verified: relative residual ``‖Res(P)‖_F / ‖P‖_F ≤ rtol``, closed-loop
spectral radius ``ρ(A − BK) < 1``, ``P`` symmetric positive semidefinite. Candidates, in order:

1. ``scipy.linalg.solve_discrete_are`` (then one Newton step if its residual is too large);
2. the structure-preserving doubling algorithm (SDA; Chu, Fan & Lin 2005) on the cross-term-free
   form ``P = Āᵀ P (I + G P)⁻¹ Ā + Q̄`` with ``Ā = A − BR⁻¹Sᵀ``, ``G = BR⁻¹Bᵀ``,
   ``Q̄ = Q − SR⁻¹Sᵀ``, followed by Newton (Hewer) refinement steps, each a Stein equation solved
   by ``scipy.linalg.solve_discrete_lyapunov``.

If neither passes the checks, :class:`DAREError` is raised with the reason (an unstabilisable
mode from the PBH test, a non-converging iteration, or the residual / spectral radius reached).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

__all__ = ["DAREError", "DAREInfo", "solve_dare", "dare_residual"]


class DAREError(np.linalg.LinAlgError):
    """No accurate stabilising solution of the DARE could be obtained (the message says why)."""


@dataclass(frozen=True)
class DAREInfo:
    """How a solution was obtained and how good it is."""

    method: str  # "scipy", "scipy+newton", "sda+newton"
    residual: float  # ‖Res(P)‖_F / max(‖P‖_F, tiny)
    spectral_radius: float  # ρ(A − BK)
    iterations: int  # SDA doublings + Newton steps (0 for scipy)


def _as_matrix(name: str, M: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    if np.iscomplexobj(M):
        raise ValueError(f"{name} must be a real matrix, got complex entries")
    try:
        arr = np.array(M, dtype=np.float64, ndmin=2)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real matrix, got {M!r}") from None
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-dimensional, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def dare_residual(A, B, Q, R, S, P) -> np.ndarray:
    """``Res(P) = AᵀPA − (AᵀPB + S)(R + BᵀPB)⁻¹(BᵀPA + Sᵀ) + Q − P``."""
    G = A.T @ P @ B + S
    M = R + B.T @ P @ B
    return A.T @ P @ A - G @ np.linalg.solve(M, G.T) + Q - P


def _gain(A, B, R, S, P) -> np.ndarray:
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)


def _assess(A, B, Q, R, S, P) -> tuple[float, float, np.ndarray]:
    K = _gain(A, B, R, S, P)
    res = dare_residual(A, B, Q, R, S, P)
    rel = float(np.linalg.norm(res) / max(np.linalg.norm(P), np.finfo(float).tiny))
    rho = float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
    return rel, rho, K


def _psd(P: np.ndarray) -> bool:
    if not np.allclose(P, P.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(P).max())):
        return False
    eig = np.linalg.eigvalsh(0.5 * (P + P.T))
    return bool(eig.min() >= -1e-9 * max(1.0, np.abs(eig).max()))


def _newton(A, B, Q, R, S, P, steps: int, rtol: float) -> tuple[np.ndarray, int]:
    """Hewer's Newton iteration from a stabilising ``P``: each step solves the Stein equation
    ``X = ΦᵀXΦ + Q − SK − KᵀSᵀ + KᵀRK`` with ``Φ = A − BK`` for the current gain ``K``."""
    best = P
    best_rel, rho, K = _assess(A, B, Q, R, S, P)
    done = 0
    for _ in range(steps):
        if rho >= 1.0 or best_rel <= 0.1 * rtol:
            break
        Phi = A - B @ K
        W = Q - S @ K - K.T @ S.T + K.T @ R @ K
        X = scipy.linalg.solve_discrete_lyapunov(Phi.T, 0.5 * (W + W.T))
        X = 0.5 * (X + X.T)
        rel, rho_x, K_x = _assess(A, B, Q, R, S, X)
        done += 1
        if not np.isfinite(rel) or rel >= best_rel:
            break
        best, best_rel, rho, K = X, rel, rho_x, K_x
    return best, done


def _sda(Abar, G, H, max_iter: int, tol: float) -> tuple[np.ndarray, int]:
    """Structure-preserving doubling for ``X = Abarᵀ X (I + G X)⁻¹ Abar + H``."""
    n = Abar.shape[0]
    I = np.eye(n)
    Ak, Gk, Hk = Abar.copy(), G.copy(), H.copy()
    for it in range(1, max_iter + 1):
        W = I + Gk @ Hk
        WA = np.linalg.solve(W, Ak)
        WG = np.linalg.solve(W, Gk)
        H_new = Hk + Ak.T @ Hk @ WA
        G_new = Gk + Ak @ WG @ Ak.T
        Ak = Ak @ WA
        Gk = 0.5 * (G_new + G_new.T)
        H_new = 0.5 * (H_new + H_new.T)
        if not np.all(np.isfinite(H_new)):
            raise DAREError("the doubling iteration diverged (no stabilising solution?)")
        change = np.linalg.norm(H_new - Hk)
        Hk = H_new
        if change <= tol * max(np.linalg.norm(Hk), np.finfo(float).tiny):
            return Hk, it
    raise DAREError(
        f"the doubling iteration did not converge in {max_iter} steps (a closed-loop mode on or "
        "near the unit circle: is (A, B) stabilisable and (Q, A) detectable?)"
    )


def _unstabilisable_modes(A: np.ndarray, B: np.ndarray) -> list[complex]:
    """Eigenvalues with ``|λ| ≥ 1`` that fail the PBH test ``rank [A − λI, B] = n``."""
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0:
            M = np.hstack([A - lam * np.eye(n), B])
            sv = np.linalg.svd(M, compute_uv=False)
            if sv[-1] <= 1e-10 * max(1.0, sv[0]):
                bad.append(complex(lam))
    return bad


def solve_dare(
    A: Any,
    B: Any,
    Q: Any,
    R: Any,
    S: Any = None,
    *,
    rtol: float = 1e-10,
    max_iter: int = 200,
    return_info: bool = False,
):
    """Stabilising solution of the DARE (module docstring) and its gain, verified.

    Args:
        A: (n, n) state matrix.  B: (n, m) input matrix.
        Q: (n, n) symmetric state weight.  R: (m, m) symmetric positive definite input weight.
        S: (n, m) state-input cross weight (default zero).
        rtol: required relative residual ``‖Res(P)‖_F / ‖P‖_F``.
        max_iter: cap on the doubling iterations.
        return_info: also return a :class:`DAREInfo`.

    Returns:
        ``(P, K)`` — ``P`` (n, n) symmetric PSD, ``K`` (m, n) with ``ρ(A − BK) < 1`` — or
        ``(P, K, info)``.

    Raises:
        ValueError: wrong shapes, complex or non-finite entries, non-symmetric ``Q``/``R``, ``R``
            not positive definite.
        DAREError: no stabilising solution to ``rtol`` (an unstabilisable mode is named).
    """
    A = _as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = _as_matrix("B", B)
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows (like A), got shape {B.shape}")
    m = B.shape[1]
    Q = _as_matrix("Q", Q, (n, n))
    R = _as_matrix("R", R, (m, m))
    S = np.zeros((n, m)) if S is None else _as_matrix("S", S, (n, m))
    for name, M in (("Q", Q), ("R", R)):
        if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(M).max())):
            raise ValueError(f"{name} must be symmetric")
    Q, R = 0.5 * (Q + Q.T), 0.5 * (R + R.T)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ValueError("R must be positive definite")
    if not (isinstance(rtol, float) and 0 < rtol < 1):
        raise ValueError(f"rtol must be a float in (0, 1), got {rtol!r}")

    failures: list[str] = []

    def accept(P: np.ndarray, method: str, iters: int):
        rel, rho, K = _assess(A, B, Q, R, S, P)
        ok = np.isfinite(rel) and rel <= rtol and rho < 1.0 and _psd(P)
        if not ok:
            failures.append(f"{method}: residual {rel:.3g}, spectral radius {rho:.12g}, PSD {_psd(P)}")
            return None
        info = DAREInfo(method, rel, rho, iters)
        return (P, K, info) if return_info else (P, K)

    # 1. scipy's generalized-Schur solver, verified (and refined if it only lacks accuracy).
    try:
        P0 = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)
        P0 = 0.5 * (P0 + P0.T)
    except (np.linalg.LinAlgError, ValueError) as exc:
        failures.append(f"scipy: {exc}")
        P0 = None
    if P0 is not None and np.all(np.isfinite(P0)):
        rel0, rho0, _ = _assess(A, B, Q, R, S, P0)
        if rho0 < 1.0 and rel0 > 1e-3 * rtol:
            P1, k = _newton(A, B, Q, R, S, P0, steps=5, rtol=1e-3 * rtol)
            out = accept(P1, "scipy+newton" if k else "scipy", k)
        else:
            out = accept(P0, "scipy", 0)
        if out is not None:
            return out

    # 2. Structure-preserving doubling, then Newton refinement.
    bad = _unstabilisable_modes(A, B)
    if bad:
        raise DAREError(
            "no stabilising solution: (A, B) is not stabilisable; uncontrollable mode(s) with "
            f"|λ| >= 1: {[complex(round(z.real, 12), round(z.imag, 12)) for z in bad]}"
        )
    Rinv_St = np.linalg.solve(R, S.T)
    Abar = A - B @ Rinv_St
    G = B @ np.linalg.solve(R, B.T)
    Hbar = Q - S @ Rinv_St
    P2, iters = _sda(Abar, 0.5 * (G + G.T), 0.5 * (Hbar + Hbar.T), max_iter, tol=1e-15)
    P2 = 0.5 * (P2 + P2.T)
    P3, k = _newton(A, B, Q, R, S, P2, steps=10, rtol=rtol)
    out = accept(P3, "sda+newton", iters + k)
    if out is not None:
        return out
    raise DAREError(
        "no accurate stabilising solution of the DARE to rtol={:g}: {}".format(rtol, "; ".join(failures))
    )
