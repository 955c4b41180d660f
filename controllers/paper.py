"""The paper's degradation-tolerant LQR and LQT, as printed (typos of docs/model.md §2 fixed).

On the discrete blocks ``A1 … A4, B1`` of the simulated model (the paper's form (1), (3): the
input's heating ``B2`` is dropped and the costate of ``d`` is not carried), backwards from
``k = N``:

- LQR, eqs. (16)-(17) with ``S_N = S̄_N + A3ᵀP̄_N A3``, ``P_N = A3ᵀP̄_N(A4 − I)``, gains
  (20)-(21), control (22) ``u_k = −K^x_k x_k − K^d_k d_k``; steady state (23)-(24).
- LQT, eqs. (33)-(35) with ``S_N = C1ᵀS̄_N C1 + A3ᵀP̄_N A3``, ``P_N = A3ᵀP̄_N(A4 − I)``,
  ``v_N = +C1ᵀS̄_N r_N`` (printed with a wrong sign), ``A1ᵀ v_{k+1}`` in (32) (printed ``A1``),
  ``B = B1`` in (37)-(39); control (36) ``u_k = −K^x_k x_k − K^d_k d_k + K^v_k v_{k+1}``.

The recursion itself is :func:`controllers._kernels.paper_recursion` (compiled); its equations
are in its docstring. Results are :class:`controllers.exact.LQDesign` with
``K_k = [K^x_k, K^d_k]`` and ``f_k = K^v_k v_{k+1}``, evaluated on the full simulated model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ema_env.cost import CostWeights
from ema_env.model import EMAModel

from . import _kernels
from .law import LQDesign

__all__ = ["PaperBlocks", "paper_blocks", "paper_design", "paper_steady_state", "paper_steady_state_design"]


@dataclass(frozen=True, eq=False)
class PaperBlocks:
    """Matrices of the paper's recursion: the model blocks and the weights in the paper's roles."""

    A1: np.ndarray
    A2: np.ndarray
    A3: np.ndarray
    A4: np.ndarray
    B1: np.ndarray
    Qx: np.ndarray  # C1ᵀQC1 (LQT, eq. (33)) or Q (LQR, eq. (16)); n×n
    Q1: np.ndarray
    R: np.ndarray
    S_N: np.ndarray  # boundary of S_k
    P_N: np.ndarray  # boundary of P_k
    Cy: np.ndarray  # C1 (track) or I5 (regulate)
    Sy_bar: np.ndarray  # S̄_N in the output space (for v_N = C1ᵀS̄_N r_N)
    Qy: np.ndarray  # Q in the output space (for q_k = C1ᵀQ r_k)
    task: str


def _c(a) -> np.ndarray:
    """A writable C-contiguous float64 copy: the one array type the kernels are compiled for (a
    read-only array is another type to numba, hence another compilation)."""
    return np.array(a, dtype=np.float64, order="C")


def _blocks(pb: PaperBlocks) -> tuple[np.ndarray, ...]:
    """``A1 … A4, B1, Qx, Q1, R`` of ``pb`` as the kernels take them (:func:`_c`)."""
    return tuple(_c(x) for x in (pb.A1, pb.A2, pb.A3, pb.A4, pb.B1, pb.Qx, pb.Q1, pb.R))


def paper_blocks(model: EMAModel, weights: CostWeights) -> PaperBlocks:
    """The boundary conditions of §3.1 (LQR) or §3.2 (LQT) and the blocks, ready to recurse."""
    A3, A4 = model.A3, model.A4
    I_l = np.eye(A4.shape[0])
    Cy = model.C1 if weights.task == "track" else np.eye(5)
    Q, S_bar, Q1, P_bar = weights.Q, weights.S_N, weights.Q1, weights.P_N
    return PaperBlocks(
        A1=_c(model.A1), A2=_c(model.A2), A3=_c(A3), A4=_c(A4), B1=_c(model.B1),
        Qx=_c(Cy.T @ Q @ Cy), Q1=_c(Q1), R=_c(weights.R),
        S_N=_c(Cy.T @ S_bar @ Cy + A3.T @ P_bar @ A3), P_N=_c(A3.T @ P_bar @ (A4 - I_l)),
        Cy=_c(Cy), Sy_bar=_c(S_bar), Qy=_c(Q), task=weights.task,
    )


def _reference_terms(pb: PaperBlocks, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(reference, dtype=np.float64)
    if r.ndim == 2 and r.shape[1] == 1:
        r = r[:, 0]
    if r.ndim != 1 or r.size < 2:
        raise ValueError(f"reference must have shape (N + 1,) with N >= 1, got {np.shape(reference)}")
    N = r.size - 1
    if pb.task == "regulate":
        return np.zeros((N, pb.A1.shape[0])), np.zeros(pb.A1.shape[0])
    q = (r[:N, None] * (pb.Qy @ pb.Cy)[0][None, :])  # q_k = C1ᵀ Q r_k
    v_N = pb.Cy.T[:, 0] * (pb.Sy_bar[0, 0] * r[N])  # v_N = +C1ᵀ S̄_N r_N
    return _c(q), _c(v_N)


def paper_design(model: EMAModel, weights: CostWeights, reference: np.ndarray) -> LQDesign:
    """The paper's finite-horizon LQT (``task="track"``) or LQR (``"regulate"``; pass zeros of
    length N + 1 as ``reference``) for ``r_0 … r_N``."""
    pb = paper_blocks(model, weights)
    q, v_N = _reference_terms(pb, reference)
    N = q.shape[0]
    m, n, l = pb.B1.shape[1], pb.A1.shape[0], pb.A4.shape[0]
    Kx = np.empty((N, m, n))
    Kd = np.empty((N, m, l))
    ff = np.empty((N, m))
    _kernels.paper_recursion(*_blocks(pb), _c(pb.S_N), _c(pb.P_N),
                             q, v_N, Kx, Kd, ff)
    return LQDesign(K=np.concatenate([Kx, Kd], axis=2), f=ff, meta={"method": "paper", "horizon": "finite"})


def paper_steady_state(
    model: EMAModel, weights: CostWeights, rtol: float = 1e-13, max_steps: int = 2_000_000
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``S∞, P∞`` by iterating (16)-(17) (or (33)-(34)) to convergence, and the steady-state
    gains ``K^x_∞, K^d_∞`` of (23)-(24).

    Raises:
        RuntimeError: if the recursion has not converged to ``rtol`` within ``max_steps``.
    """
    pb = paper_blocks(model, weights)
    m, n, l = pb.B1.shape[1], pb.A1.shape[0], pb.A4.shape[0]
    chunk = 1000
    q = np.zeros((chunk, n))
    zero_v = np.zeros(n)
    Kx = np.empty((chunk, m, n))
    Kd = np.empty((chunk, m, l))
    ff = np.empty((chunk, m))
    S, P = pb.S_N, pb.P_N
    blocks = _blocks(pb)
    done = 0
    while done < max_steps:
        S_new, P_new, _ = _kernels.paper_recursion(*blocks, _c(S), _c(P), q, zero_v, Kx, Kd, ff)
        done += chunk
        dS = np.linalg.norm(S_new - S) / max(np.linalg.norm(S_new), 1e-300)
        dP = np.linalg.norm(P_new - P) / max(np.linalg.norm(P_new), 1e-300)
        S, P = S_new, P_new
        if not (np.all(np.isfinite(S)) and np.all(np.isfinite(P))):
            raise RuntimeError("the paper's recursion diverged (non-finite S_k or P_k)")
        if dS <= rtol and dP <= rtol:
            # The last chunk's first gains use S_{k+1} of the converged iterate.
            return S, P, Kx[0].copy(), Kd[0].copy()
    raise RuntimeError(f"the paper's recursion did not converge to rtol={rtol:g} in {max_steps} steps")


def paper_steady_state_design(model: EMAModel, weights: CostWeights, reference: np.ndarray) -> LQDesign:
    """Steady-state gains (23)-(24) with the feed-forward ``K^v_∞ v_{k+1}`` of (35)-(36) run
    backwards for ``r_0 … r_N`` with ``S = S∞`` (and ``v_N = C1ᵀS̄_N r_N``)."""
    pb = paper_blocks(model, weights)
    S, _, Kx, Kd = paper_steady_state(model, weights)
    q, v_N = _reference_terms(pb, reference)
    n = pb.A1.shape[0]
    G1 = pb.B1 @ np.linalg.solve(pb.R, pb.B1.T)
    SW = S @ np.linalg.inv(np.eye(n) + G1 @ S)
    # (35) as v_k = q_k + A1ᵀv − Kᵀ B1ᵀ v with Kᵀ = A1ᵀ S W B1 R⁻¹, and f_k = K^v v_{k+1}.
    Keff = (pb.A1.T @ SW @ pb.B1 @ np.linalg.inv(pb.R)).T
    Kv = np.linalg.solve(pb.R + pb.B1.T @ S @ pb.B1, pb.B1.T)
    f = np.empty((q.shape[0], pb.B1.shape[1]))
    rho = np.zeros(q.shape[0])
    _kernels.feedforward(_c(pb.A1), _c(pb.B1), _c(Keff[None]), _c(Kv[None]), q, rho, v_N, 0.0, f)
    K = np.concatenate([Kx, Kd], axis=1)[None]
    return LQDesign(K=_c(K), f=f, meta={"method": "paper", "horizon": "infinite"})
