"""The exact optimum of docs/model.md §2 on the simulated discrete model, finite and infinite horizon.

Problem (:mod:`controllers.problem`): minimise over ``u_0 … u_{N−1}``

    J = Σ_{k<N} [zᵀQz z + 2zᵀNzu u + uᵀRu u − 2q_kᵀz + ρ_k] + z_Nᵀ P_N z_N − 2v_Nᵀz_N + c_N,
    z_{k+1} = A z_k + B u_k.

Dynamic programming gives ``V_k(z) = zᵀP_k z − 2v_kᵀz + c_k`` and the optimal policy
``u_k = −K_k z_k + f_k`` from the backward recursions (Riccati with cross term)

    M_k = Ru + BᵀP_{k+1}B,  K_k = M_k⁻¹(BᵀP_{k+1}A + Nzuᵀ),
    P_k = Qz + AᵀP_{k+1}A − (AᵀP_{k+1}B + Nzu) K_k,
    f_k = M_k⁻¹Bᵀv_{k+1},   v_k = q_k + (A − BK_k)ᵀ v_{k+1},
    c_k = ρ_k + c_{k+1} − (Bᵀv_{k+1})ᵀ f_k,

so ``J* = z_0ᵀP_0z_0 − 2v_0ᵀz_0 + c_0``. Unlike the paper's recursion this keeps the costate of
``d`` and the input's heating ``B2``; it agrees with the KKT solution of the whole quadratic
program to round-off (tests). The recursions run in compiled loops (:mod:`controllers._kernels`);
memory is O(N·n·m) for the gains, not O(N·n²).

Infinite horizon: ``K∞`` from :func:`controllers.dare.solve_dare` (verified), and the
steady-state tracker ``u_k = −K∞ z_k + f_k`` with the same ``v`` recursion for ``Φ = A − BK∞``
and the finite-horizon boundary ``v_N = CyᵀS̄_N r_N`` (Lewis, Vrabie & Syrmos, *Optimal Control*,
§4.4, the suboptimal steady-state tracker). Holding ``r_N`` for ever instead
(``v_N = (I − Φᵀ)⁻¹ q(r_N)``) is not used: with the degradation mode at ``|λ| ≈ 1 − 1e-5`` it
prices a heating that lasts for ever and wrecks the tracking within the episode.
"""

from __future__ import annotations

import numpy as np

from ema_env.cost import CostWeights
from ema_env.model import EMAModel

from . import _kernels
from .dare import solve_dare
from .law import LQDesign
from .problem import AugmentedLQ, augmented_lq, plant_lq, tracking_terms

__all__ = [
    "LQDesign",
    "riccati_gains",
    "lq_design",
    "exact_design",
    "classical_design",
    "steady_state_design",
    "steady_state_lq_design",
    "optimal_cost",
]


def _contig(a: np.ndarray) -> np.ndarray:
    """A writable C-contiguous float64 copy: the one array type the kernels are compiled for (a
    read-only array is another type to numba, hence another compilation)."""
    return np.array(a, dtype=np.float64, order="C")


def riccati_gains(lq: AugmentedLQ, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gains ``K_k`` and ``L_k = M_k⁻¹Bᵀ`` (both (N, m, n)) and ``P_0`` of the backward recursion."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ValueError(f"N (the horizon) must be an integer >= 1, got {N!r}")
    n, m = lq.B.shape
    K = np.empty((int(N), m, n))
    L = np.empty((int(N), m, n))
    P0 = _kernels.riccati_gains(
        _contig(lq.A), _contig(lq.B), _contig(lq.Qz), _contig(lq.Nzu), _contig(lq.Ru), _contig(lq.P_N),
        int(N), K, L,
    )
    return K, L, P0


def lq_design(
    lq: AugmentedLQ,
    reference: np.ndarray,
    gains: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    meta: dict | None = None,
) -> LQDesign:
    """Exact finite-horizon design for references ``r_0 … r_N`` (N inferred from their length).

    ``gains`` (from :func:`riccati_gains` with the same N) may be passed to skip the Riccati part:
    the gains do not depend on the reference.
    """
    q, rho, v_N, c_N = tracking_terms(lq, reference)
    N = q.shape[0]
    if N < 1:
        raise ValueError("reference must have at least 2 samples (N >= 1)")
    if gains is None:
        gains = riccati_gains(lq, N)
    K, L, P0 = gains
    if K.shape[0] != N:
        raise ValueError(f"gains are for N = {K.shape[0]}, the reference gives N = {N}")
    f = np.empty((N, lq.B.shape[1]))
    v0, c0 = _kernels.feedforward(_contig(lq.A), _contig(lq.B), K, L, q, _contig(rho), _contig(v_N), float(c_N), f)
    return LQDesign(K=K, f=f, P0=P0, v0=v0, c0=float(c0), meta=dict(meta or {}))


def _pad_d(design: LQDesign) -> LQDesign:
    """Extend a plant-only design (n = 5) with zero gains on ``d``."""
    K = np.concatenate([design.K, np.zeros(design.K.shape[:2] + (1,))], axis=2)
    return LQDesign(K=K, f=design.f, meta=design.meta)


def exact_design(model: EMAModel, weights: CostWeights, reference: np.ndarray) -> LQDesign:
    """The exact finite-horizon LQT (``task="track"``) or LQR (``task="regulate"``) of docs/model.md §3
    for references ``r_0 … r_N`` (for the regulator pass ``np.zeros(N + 1)``)."""
    lq = augmented_lq(model, weights)
    return lq_design(lq, reference, meta={"method": "exact", "horizon": "finite"})


def classical_design(model: EMAModel, weights: CostWeights, reference: np.ndarray, horizon: str = "finite") -> LQDesign:
    """The degradation-blind tracker: the LQT of the plant part alone (``Q1 = 0``, no ``d``),
    with zero gain on ``d``; evaluated on the full cost it is the classical baseline."""
    lq = plant_lq(model, weights)
    if horizon == "finite":
        d = lq_design(lq, reference, meta={"method": "classical", "horizon": "finite"})
    else:
        d = steady_state_lq_design(lq, reference, meta={"method": "classical", "horizon": "infinite"})
    return _pad_d(d)


def steady_state_lq_design(lq: AugmentedLQ, reference: np.ndarray, meta: dict | None = None,
                           solution: tuple[np.ndarray, np.ndarray] | None = None) -> LQDesign:
    """Fixed gains ``K∞`` (verified DARE, or its ``solution`` ``(P, K)`` from :func:`solve_dare`
    when the caller has it) and the backward feed-forward for ``r_0 … r_N``.

    Raises:
        controllers.DAREError: the DARE has no accurate stabilising solution.
    """
    P, K = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu) if solution is None else solution
    n, m = lq.B.shape
    M = lq.Ru + lq.B.T @ P @ lq.B
    L = np.linalg.solve(M, lq.B.T)
    q, rho, v_N, _ = tracking_terms(lq, reference)
    N = q.shape[0]
    f = np.empty((N, m))
    _kernels.feedforward(_contig(lq.A), _contig(lq.B), _contig(K[None]), _contig(L[None]), q, _contig(rho),
                         _contig(v_N), 0.0, f)
    info = dict(meta or {})
    info["P_inf"] = P
    return LQDesign(K=K[None].copy(), f=f, meta=info)


def steady_state_design(model: EMAModel, weights: CostWeights, reference: np.ndarray) -> LQDesign:
    """The exact infinite-horizon LQR gain with the steady-state tracker's feed-forward."""
    lq = augmented_lq(model, weights)
    return steady_state_lq_design(lq, reference, meta={"method": "exact", "horizon": "infinite"})


def optimal_cost(model: EMAModel, weights: CostWeights, reference: np.ndarray, z0: np.ndarray) -> float:
    """``J*`` of docs/model.md §2 (with terminal term) from ``z0`` for references ``r_0 … r_N``."""
    return exact_design(model, weights, reference).cost_to_go(z0)
