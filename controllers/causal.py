"""Causal infinite-horizon LQT: no future reference beyond what the controller observes.

Kiumarsi, Lewis, Modares, Karimpour & Naghibi-Sistani, "Reinforcement Q-learning for optimal
tracking control of linear discrete-time systems with unknown dynamics", Automatica 50 (2014):
the reference is the output of a generator ``w_{k+1} = F w_k``, ``r_k = e1ᵀ w_k``, and the
tracker minimises the discounted cost

    Σ_k γ^k [(C z_k − r_k)ᵀQ(C z_k − r_k) + u_kᵀ R u_k + Δd_kᵀ Q1 Δd_k],   0 < γ ≤ 1,

over the augmented state ``X = [z; w]``: ``X_{k+1} = T X_k + B_a u_k`` with ``T = [[A, 0], [0, F]]``,
``B_a = [B; 0]``. With ``X̃_k = γ^{k/2} X_k`` this is an undiscounted LQR on ``(√γ T, √γ B_a)``,
solved by the verified :func:`controllers.dare.solve_dare`; the policy is ``u = −K_z z − K_w w``.

Here the generator state is the reference window the environment observes,
``w_k = [r_k, r_{k+1} … r_{k+H}]`` (``H = preview_steps``), and ``F`` shifts it and holds the last
sample (``r_{k+H+1} := r_{k+H}``): the controller assumes the reference stays where the preview
ends, which is all it can know. ``F`` has an eigenvalue 1, so ``γ < 1`` is required for a
stabilising solution (the augmented system is not stabilisable at ``γ = 1``).
"""

from __future__ import annotations

import numpy as np

from ema_env.cost import CostWeights
from ema_env.model import EMAModel

from .dare import solve_dare
from .problem import augmented_lq

__all__ = ["DEFAULT_GAMMA", "shift_generator", "causal_gain"]

#: Default discount. Chosen on held-out random_steps episodes (seeds 10_000…10_019, not in the
#: evaluation suite) among {0.99, 0.995, 0.998, 0.999, 0.9995, 0.9999}: see docs/results.md.
DEFAULT_GAMMA = 0.999


def shift_generator(window: int) -> np.ndarray:
    """``F`` (window × window) that shifts ``[r_k … r_{k+H}]`` by one and holds the last sample."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    F = np.zeros((window, window))
    for i in range(window - 1):
        F[i, i + 1] = 1.0
    F[window - 1, window - 1] = 1.0
    return F


def causal_gain(
    model: EMAModel, weights: CostWeights, F: np.ndarray | None = None, gamma: float = DEFAULT_GAMMA,
    window: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Gains ``(K_z, K_w)`` of the causal LQT (``task="track"``) or, for ``task="regulate"``,
    of the discounted LQR (``K_w`` empty).

    Args:
        F: reference generator (q × q); default :func:`shift_generator` of size ``window``.
        gamma: discount in (0, 1]; must be < 1 when ``F`` has an eigenvalue on the unit circle.

    Raises:
        ValueError: bad ``gamma`` or ``F``; DAREError: no stabilising solution.
    """
    if not (isinstance(gamma, (int, float)) and 0.0 < gamma <= 1.0):
        raise ValueError(f"gamma must be a number in (0, 1], got {gamma!r}")
    lq = augmented_lq(model, weights)
    n, m = lq.B.shape
    sg = np.sqrt(gamma)
    if weights.task == "regulate":
        _, K = solve_dare(sg * lq.A, sg * lq.B, lq.Qz, lq.Ru, lq.Nzu)
        return K, np.zeros((m, 0))
    F = shift_generator(window) if F is None else np.atleast_2d(np.asarray(F, dtype=np.float64))
    q = F.shape[0]
    if F.shape != (q, q) or not np.all(np.isfinite(F)):
        raise ValueError(f"F must be a finite square matrix, got shape {F.shape}")
    e1 = np.zeros((1, q))
    e1[0, 0] = 1.0
    T = np.block([[lq.A, np.zeros((n, q))], [np.zeros((q, n)), F]])
    Ba = np.vstack([lq.B, np.zeros((q, m))])
    Ca = np.hstack([lq.Cy, -e1])
    Ea = np.hstack([model.E, np.zeros((1, q))])
    Qa = Ca.T @ lq.Qy @ Ca + Ea.T @ weights.Q1 @ Ea
    Na = np.vstack([lq.Nzu, np.zeros((q, m))])
    _, K = solve_dare(sg * T, sg * Ba, 0.5 * (Qa + Qa.T), lq.Ru, Na)
    return K[:, :n], K[:, n:]
