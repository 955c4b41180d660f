"""Compiled (numba) backward recursions. Pure loops over small dense matrices; the public,
documented entry points are in :mod:`controllers.exact` and :mod:`controllers.paper`.

Numba is used because the recursions are sequential in ``k`` and the paper's Fig. 3 horizon is
``N = 300000``: a per-stage numpy loop pays ~20 µs of interpreter overhead per stage. The
kernels are compiled once per machine (``cache=True``).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _mm(X, Y, out):  # pragma: no cover - compiled
    """out = X @ Y for small dense matrices (no allocation)."""
    for i in range(X.shape[0]):
        for j in range(Y.shape[1]):
            s = 0.0
            for l in range(X.shape[1]):
                s += X[i, l] * Y[l, j]
            out[i, j] = s


@nb.njit(cache=True)
def _solve(M, Y, out, work):  # pragma: no cover - compiled
    """out = M⁻¹ Y by Gaussian elimination with partial pivoting (M square, small).

    ``work`` is an (n, n + k) scratch array. Raises ZeroDivisionError on an exactly singular M.
    """
    n = M.shape[0]
    k = Y.shape[1]
    for i in range(n):
        for j in range(n):
            work[i, j] = M[i, j]
        for j in range(k):
            work[i, n + j] = Y[i, j]
    for c in range(n):
        p = c
        best = abs(work[c, c])
        for r in range(c + 1, n):
            if abs(work[r, c]) > best:
                best = abs(work[r, c])
                p = r
        if best == 0.0:
            raise ZeroDivisionError("singular matrix in a Riccati step")
        if p != c:
            for j in range(n + k):
                t = work[c, j]
                work[c, j] = work[p, j]
                work[p, j] = t
        piv = work[c, c]
        for r in range(c + 1, n):
            fct = work[r, c] / piv
            if fct != 0.0:
                for j in range(c, n + k):
                    work[r, j] -= fct * work[c, j]
    for c in range(n - 1, -1, -1):
        for j in range(k):
            s = work[c, n + j]
            for l in range(c + 1, n):
                s -= work[c, l] * out[l, j]
            out[c, j] = s / work[c, c]


@nb.njit(cache=True)
def riccati_gains(A, B, Qz, Nzu, Ru, P_N, N, K, L):  # pragma: no cover - compiled
    """Backward Riccati recursion with a state-input cross term, k = N−1 … 0:

        M_k = Ru + Bᵀ P_{k+1} B,   G_k = Aᵀ P_{k+1} B + Nzu
        K_k = M_k⁻¹ G_kᵀ,          L_k = M_k⁻¹ Bᵀ
        P_k = Qz + Aᵀ P_{k+1} A − G_k K_k      (symmetrised)

    Writes ``K[k]`` (m×n) and ``L[k]`` (m×n) in place; returns ``P_0``.
    """
    n = A.shape[0]
    m = B.shape[1]
    P = P_N.copy()
    PA = np.empty((n, n))
    PB = np.empty((n, m))
    G = np.empty((n, m))
    M = np.empty((m, m))
    Pn = np.empty((n, n))
    GB = np.empty((m, 2 * n))
    KL = np.empty((m, 2 * n))
    work = np.empty((m, m + 2 * n))
    for k in range(N - 1, -1, -1):
        for i in range(n):
            for j in range(m):
                s = 0.0
                for l in range(n):
                    s += P[i, l] * B[l, j]
                PB[i, j] = s
            for j in range(n):
                s = 0.0
                for l in range(n):
                    s += P[i, l] * A[l, j]
                PA[i, j] = s
        for i in range(m):
            for j in range(m):
                s = Ru[i, j]
                for l in range(n):
                    s += B[l, i] * PB[l, j]
                M[i, j] = s
        for i in range(n):
            for j in range(m):
                s = Nzu[i, j]
                for l in range(n):
                    s += A[l, i] * PB[l, j]
                G[i, j] = s
        if m == 1:
            inv = 1.0 / M[0, 0]
            for j in range(n):
                K[k, 0, j] = inv * G[j, 0]
                L[k, 0, j] = inv * B[j, 0]
        else:
            for i in range(n):
                for j in range(m):
                    GB[j, i] = G[i, j]
                    GB[j, n + i] = B[i, j]
            _solve(M, GB, KL, work)
            for i in range(m):
                for j in range(n):
                    K[k, i, j] = KL[i, j]
                    L[k, i, j] = KL[i, n + j]
        for i in range(n):
            for j in range(n):
                s = Qz[i, j]
                for l in range(n):
                    s += A[l, i] * PA[l, j]
                for l in range(m):
                    s -= G[i, l] * K[k, l, j]
                Pn[i, j] = s
        for i in range(n):
            for j in range(i, n):
                s = 0.5 * (Pn[i, j] + Pn[j, i])
                P[i, j] = s
                P[j, i] = s
    return P


@nb.njit(cache=True)
def feedforward(A, B, K, L, q, rho, v_N, c_N, f):  # pragma: no cover - compiled
    """Backward recursion of the reference terms for fixed gains, k = N−1 … 0:

        f_k = L_k v_{k+1}
        c_k = ρ_k + c_{k+1} − (Bᵀ v_{k+1})ᵀ f_k
        v_k = q_k + Aᵀ v_{k+1} − K_kᵀ Bᵀ v_{k+1}

    ``K``, ``L``: (N, m, n) or (1, m, n) (constant gains). Writes ``f[k]`` (m,) in place;
    returns ``(v_0, c_0)``.
    """
    n = A.shape[0]
    m = B.shape[1]
    N = q.shape[0]
    const = K.shape[0] == 1
    v = v_N.copy()
    vn = np.empty(n)
    Btv = np.empty(m)
    c = c_N
    for k in range(N - 1, -1, -1):
        kk = 0 if const else k
        for j in range(m):
            s = 0.0
            for l in range(n):
                s += B[l, j] * v[l]
            Btv[j] = s
        for i in range(m):
            s = 0.0
            for l in range(n):
                s += L[kk, i, l] * v[l]
            f[k, i] = s
        s = 0.0
        for j in range(m):
            s += Btv[j] * f[k, j]
        c = rho[k] + c - s
        for i in range(n):
            s = q[k, i]
            for l in range(n):
                s += A[l, i] * v[l]
            for j in range(m):
                s -= K[kk, j, i] * Btv[j]
            vn[i] = s
        for i in range(n):
            v[i] = vn[i]
    return v, c


@nb.njit(cache=True)
def paper_recursion(A1, A2, A3, A4, B1, Qx, Q1, R, S_N, P_N, q, v_N, Kx, Kd, ff):  # pragma: no cover
    """The paper's recursions (33)-(35) with the gains (37)-(39), k = N−1 … 0 (LQR: q = 0,
    v_N = 0 gives (16)-(17), (20)-(21)). With ``G1 = B1R⁻¹B1ᵀ`` and ``W = (I + G1 S_{k+1})⁻¹``:

        S_k    = Qx + A3ᵀQ1A3 + A1ᵀ S_{k+1} W (A1 − G1 P_{k+1} A3) + A1ᵀ P_{k+1} A3
        P_k    = A1ᵀ S_{k+1} W (A2 − G1 P_{k+1} A4) + A1ᵀ P_{k+1} A4 + A3ᵀ Q1 (A4 − I)
        v_k    = A1ᵀ v_{k+1} − A1ᵀ S_{k+1} W G1 v_{k+1} + q_k
        K^x_k  = (R + B1ᵀS_{k+1}B1)⁻¹ B1ᵀ (S_{k+1}A1 + P_{k+1}A3)
        K^d_k  = (R + B1ᵀS_{k+1}B1)⁻¹ B1ᵀ (S_{k+1}A2 + P_{k+1}A4)
        ff_k   = K^v_k v_{k+1} = (R + B1ᵀS_{k+1}B1)⁻¹ B1ᵀ v_{k+1}

    ``W`` is formed as printed, by solving ``(I + G1 S_{k+1}) W = I``. Writes ``Kx[k]`` (m×n),
    ``Kd[k]`` (m×l), ``ff[k]`` (m,); returns ``(S_0, P_0, v_0)``.
    """
    n = A1.shape[0]
    l = A4.shape[0]
    m = B1.shape[1]
    N = q.shape[0]
    B1t = np.ascontiguousarray(B1.T)
    A1t = np.ascontiguousarray(A1.T)
    A3t = np.ascontiguousarray(A3.T)
    RB = np.empty((m, n))
    _solve(R, B1t, RB, np.empty((m, m + n)))
    G1 = np.empty((n, n))
    _mm(B1, RB, G1)
    I_l = np.eye(l)
    tmp_nl = np.empty((n, l))
    Qs = Qx.copy()
    t1 = np.empty((l, n))
    _mm(Q1, A3, t1)
    t2 = np.empty((n, n))
    _mm(A3t, t1, t2)
    Qs += t2
    Pc = np.empty((n, l))
    t3 = np.empty((l, l))
    _mm(Q1, A4 - I_l, t3)
    _mm(A3t, t3, Pc)
    S = S_N.copy()
    P = P_N.copy()
    v = v_N.reshape(n, 1).copy()
    # work arrays
    SB = np.empty((n, m))
    M = np.empty((m, m))
    SA1 = np.empty((n, n))
    PA3 = np.empty((n, n))
    SA2 = np.empty((n, l))
    PA4 = np.empty((n, l))
    X = np.empty((n, n))
    Y = np.empty((n, l))
    BX = np.empty((m, n))
    BY = np.empty((m, l))
    Bv = np.empty((m, 1))
    out_mn = np.empty((m, n))
    out_ml = np.empty((m, l))
    out_m1 = np.empty((m, 1))
    wk_m = np.empty((m, m + n + l + 1))
    IS = np.empty((n, n))
    I_n = np.eye(n)
    Wm = np.empty((n, n))
    SW = np.empty((n, n))
    wk_n = np.empty((n, 2 * n))
    AtSW = np.empty((n, n))
    GPA3 = np.empty((n, n))
    GPA4 = np.empty((n, l))
    T = np.empty((n, n))
    Tn_l = np.empty((n, l))
    S_new = np.empty((n, n))
    P_new = np.empty((n, l))
    Gv = np.empty((n, 1))
    v_new = np.empty((n, 1))
    for k in range(N - 1, -1, -1):
        # gains (37)-(39) from S_{k+1}, P_{k+1}, v_{k+1}
        _mm(S, B1, SB)
        _mm(B1t, SB, M)
        for i in range(m):
            for j in range(m):
                M[i, j] += R[i, j]
        _mm(S, A1, SA1)
        _mm(P, A3, PA3)
        _mm(S, A2, SA2)
        _mm(P, A4, PA4)
        for i in range(n):
            for j in range(n):
                X[i, j] = SA1[i, j] + PA3[i, j]
            for j in range(l):
                Y[i, j] = SA2[i, j] + PA4[i, j]
        _mm(B1t, X, BX)
        _mm(B1t, Y, BY)
        _mm(B1t, v, Bv)
        _solve(M, BX, out_mn, wk_m)
        _solve(M, BY, out_ml, wk_m)
        _solve(M, Bv, out_m1, wk_m)
        for i in range(m):
            for j in range(n):
                Kx[k, i, j] = out_mn[i, j]
            for j in range(l):
                Kd[k, i, j] = out_ml[i, j]
            ff[k, i] = out_m1[i, 0]
        # S W with W = (I + G1 S)⁻¹, as printed
        _mm(G1, S, IS)
        for i in range(n):
            IS[i, i] += 1.0
        _solve(IS, I_n, Wm, wk_n)
        _mm(S, Wm, SW)
        _mm(A1t, SW, AtSW)
        # (33): S_k
        _mm(G1, P, tmp_nl)
        _mm(tmp_nl, A3, GPA3)
        for i in range(n):
            for j in range(n):
                T[i, j] = A1[i, j] - GPA3[i, j]
        _mm(AtSW, T, S_new)
        _mm(A1t, PA3, T)
        for i in range(n):
            for j in range(n):
                S_new[i, j] += Qs[i, j] + T[i, j]
        # (34): P_k
        _mm(tmp_nl, A4, GPA4)
        for i in range(n):
            for j in range(l):
                Tn_l[i, j] = A2[i, j] - GPA4[i, j]
        _mm(AtSW, Tn_l, P_new)
        _mm(A1t, PA4, Tn_l)
        for i in range(n):
            for j in range(l):
                P_new[i, j] += Tn_l[i, j] + Pc[i, j]
        # (35): v_k
        _mm(G1, v, Gv)
        _mm(AtSW, Gv, v_new)
        _mm(A1t, v, Gv)
        for i in range(n):
            v_new[i, 0] = Gv[i, 0] - v_new[i, 0] + q[k, i]
        for i in range(n):
            for j in range(n):
                S[i, j] = S_new[i, j]
            for j in range(l):
                P[i, j] = P_new[i, j]
            v[i, 0] = v_new[i, 0]
    return S, P, v[:, 0].copy()
