"""Benchmark of the exact finite-horizon LQT design (``ema-degradation bench lqt``).

The paper's Fig. 3 horizon ``N = 300000`` with a constant 1-rad reference: gains ``K_k`` and
feed-forward ``f_k`` from the compiled recursions of :mod:`controllers.exact`, against a
straightforward per-stage numpy recursion of the same equations in the same run; the two must
give the same gains and feed-forward to 1e-9 relative.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ema_env.cost import make_weights
from ema_env.model import EMAModel

from .exact import lq_design
from .problem import augmented_lq, tracking_terms

__all__ = ["numpy_reference_design", "bench_lqt_design"]


def numpy_reference_design(lq, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same backward recursions (see :mod:`controllers.exact`), one numpy call per operation
    per stage: the straightforward implementation the compiled one is measured against."""
    q, _, v_N, _ = tracking_terms(lq, reference)
    N = q.shape[0]
    A, B, Qz, Nzu, Ru = lq.A, lq.B, lq.Qz, lq.Nzu, lq.Ru
    n, m = B.shape
    K = np.empty((N, m, n))
    f = np.empty((N, m))
    P = lq.P_N.copy()
    v = v_N.copy()
    for k in range(N - 1, -1, -1):
        M = Ru + B.T @ P @ B
        G = A.T @ P @ B + Nzu
        Kk = np.linalg.solve(M, G.T)
        f[k] = np.linalg.solve(M, B.T @ v)
        K[k] = Kk
        v = q[k] + (A - B @ Kk).T @ v
        P = Qz + A.T @ P @ A - G @ Kk
        P = 0.5 * (P + P.T)
    return K, f


def bench_lqt_design(quick: bool = False, N: int | None = None, repeats: int = 3) -> dict[str, Any]:
    """Time both designs at horizon ``N`` (default 300000; ``quick``: 30000) and compare them."""
    if N is None:
        N = 30_000 if quick else 300_000
    model = EMAModel()
    weights = make_weights("track", Q1=1e8)
    lq = augmented_lq(model, weights)
    r = np.ones(N + 1)
    t0 = time.perf_counter()
    lq_design(lq, r[:3])  # first call: loads (or compiles and caches) the kernels
    first_call = time.perf_counter() - t0
    fast = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        design = lq_design(lq, r)
        fast.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    K_np, f_np = numpy_reference_design(lq, r)
    slow = time.perf_counter() - t0
    dK = float(np.max(np.abs(design.K - K_np)) / np.max(np.abs(K_np)))
    df = float(np.max(np.abs(design.f - f_np)) / max(np.max(np.abs(f_np)), 1e-300))
    n, m = lq.B.shape
    out_bytes = design.K.nbytes * 2 + design.f.nbytes  # K, L = M⁻¹Bᵀ, f: O(N·n·m)
    return {
        "N": N,
        "kernel_load_or_compile_s": first_call,
        "exact_design_s": min(fast),
        "numpy_per_stage_s": slow,
        "gain_rel_diff": dK,
        "feedforward_rel_diff": df,
        "stored_bytes": out_bytes,
        "stored_bytes_per_stage": out_bytes / N,
        "ratios": {"speedup_vs_numpy": slow / min(fast), "design_seconds": min(fast),
                   "gain_rel_diff": max(dK, df)},
        "goals": {"speedup_vs_numpy": 10.0, "design_seconds": 1.0, "gain_rel_diff": 1e-9},
        "lower_is_better": ("design_seconds", "gain_rel_diff"),
    }
