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



@nb.njit(cache=True)
def _mpc_pass(A0, B0, Qc, qc, R, Q1, E, b, Pf, pf, z0, umax, act, Kh, Ps, vs, Ks, fs, U, Z, g, pi, wd):  # pragma: no cover
    """One backward Riccati pass and one forward rollout of the horizon QP of :func:`mpc_plan`.

    Stage ``j``: ``A_j = A0`` with row 5 replaced by ``e_5ᵀ + E[j]``, ``B_j = B0`` with
    ``B_j[5] = b[j]``; cost ``zᵀQc z + wd[j] d² − 2qc[j]ᵀz + R u² + Q1 (E[j]ᵀz + b[j] u)²``
    (``wd``: a weight on the temperature ``d = z[5]`` per stage, the ageing term's expansion). The input of a
    stage is free (``act[j] = 0``), held at ``act[j]·umax`` (``act[j] = ±1``) or given by the law
    ``u = −Kh[j]ᵀz`` (``act[j] = 2``: a node group's current held at zero). Writes the value
    functions ``V_j = zᵀPs[j]z − 2vs[j]ᵀz`` (``j = h`` the terminal), the laws (``u = −Ks[j]ᵀz +
    fs[j]``), the plan ``U``, ``Z``, the gradient ``g[j] = ∂J/∂u_j`` and the heat price
    ``pi[j] = ∂J/∂heat_j`` (the later inputs on their laws: envelope theorem).
    """
    h = U.size
    n = 6
    At = np.empty((n, n))
    Bt = np.empty(n)
    PA = np.empty((n, n))
    PB = np.empty(n)
    G = np.empty(n)
    for i in range(n):
        vs[h, i] = pf[i]
        for c in range(n):
            Ps[h, i, c] = Pf[i, c]
    for j in range(h - 1, -1, -1):
        for i in range(5):
            for c in range(n):
                At[i, c] = A0[i, c]
            Bt[i] = B0[i]
        for c in range(n):
            At[5, c] = E[j, c]
        At[5, 5] += 1.0
        Bt[5] = b[j]
        bj = b[j]
        P1 = Ps[j + 1]
        v1 = vs[j + 1]
        aj = act[j]
        Ru = R + Q1 * bj * bj
        if aj == 2:  # closed-loop stage: A_cl = A − B Khᵀ, u = −Khᵀz
            for i in range(n):
                for c in range(n):
                    At[i, c] -= Bt[i] * Kh[j, c]
        for i in range(n):
            s = 0.0
            for l in range(n):
                s += P1[i, l] * Bt[l]
            PB[i] = s
            for c in range(n):
                s = 0.0
                for l in range(n):
                    s += P1[i, l] * At[l, c]
                PA[i, c] = s
        Btv = 0.0
        BtPB = 0.0
        for l in range(n):
            Btv += Bt[l] * v1[l]
            BtPB += Bt[l] * PB[l]
        for i in range(n):  # G = AᵀP'B + N (N = Q1 E b); A the closed loop's on a law stage
            s = Q1 * E[j, i] * bj
            for l in range(n):
                s += At[l, i] * PB[l]
            G[i] = s
        if aj == 0:
            M = Ru + BtPB
            f = Btv / M
            for i in range(n):
                Ks[j, i] = G[i] / M
        elif aj == 2:
            f = 0.0
            for i in range(n):
                Ks[j, i] = Kh[j, i]
        else:
            f = aj * umax
            for i in range(n):
                Ks[j, i] = 0.0
        fs[j] = f
        for i in range(n):
            s = qc[j, i] - G[i] * f
            for l in range(n):
                s += At[l, i] * v1[l]
            vs[j, i] = s
        for i in range(n):
            for c in range(i, n):
                s = Qc[i, c] + Q1 * E[j, i] * E[j, c]
                if i == 5 and c == 5:
                    s += wd[j]
                for l in range(n):
                    s += At[l, i] * PA[l, c]
                if aj == 0:
                    s -= G[i] * Ks[j, c]
                elif aj == 2:  # − N Khᵀ − Kh Nᵀ + Ru Kh Khᵀ
                    s += -Q1 * bj * (E[j, i] * Kh[j, c] + Kh[j, i] * E[j, c]) + Ru * Kh[j, i] * Kh[j, c]
                Ps[j, i, c] = s
                Ps[j, c, i] = s
    for i in range(n):
        Z[0, i] = z0[i]
    for j in range(h):
        u = fs[j]
        for i in range(n):
            u -= Ks[j, i] * Z[j, i]
        U[j] = u
        dd = b[j] * u
        for c in range(n):
            dd += E[j, c] * Z[j, c]
        for i in range(5):
            s = B0[i] * u
            for c in range(n):
                s += A0[i, c] * Z[j, c]
            Z[j + 1, i] = s
        Z[j + 1, 5] = Z[j, 5] + dd
        P1 = Ps[j + 1]
        v1 = vs[j + 1]
        s = R * u + Q1 * b[j] * dd
        for i in range(5):
            lam = -v1[i]
            for c in range(n):
                lam += P1[i, c] * Z[j + 1, c]
            s += B0[i] * lam
        lam = -v1[5]
        for c in range(n):
            lam += P1[5, c] * Z[j + 1, c]
        s += b[j] * lam
        g[j] = 2.0 * s
        pi[j] = 2.0 * (Q1 * dd + lam)


@nb.njit(cache=True)
def _heat_rows(plan_abs, e_lin, b_lin, Gg, hg, a4m1, sig, E, b):  # pragma: no cover - compiled
    """``Δd_j = E[j]ᵀz + b[j]u``: the linear model's row, or the abs model's groups with signs
    ``sig`` (0: a group held at zero current, which adds no heat)."""
    h = b.size
    for j in range(h):
        if plan_abs:
            for c in range(5):
                s = 0.0
                for p in range(Gg.shape[0]):
                    s += sig[j, p] * Gg[p, c]
                E[j, c] = s
            s = 0.0
            for p in range(Gg.shape[0]):
                s += sig[j, p] * hg[p]
            b[j] = s
            E[j, 5] = a4m1
        else:
            for c in range(6):
                E[j, c] = e_lin[c]
            b[j] = b_lin


@nb.njit(cache=True)
def mpc_plan(A0, B0, Qc, qc, R, Q1, plan_abs, e_lin, b_lin, Gg, hg, a4m1, Pf, pf, z0, umax, act, sig,
             max_it, sign_tol, Ps, vs, Ks, fs, U, Z, g, E, b, Kh, pi, wd, cost_tol, LIM=4):  # pragma: no cover - compiled
    """The horizon QP of :class:`controllers.mpc.MPCController` (``h = U.size`` stages, one input)
    by Riccati passes (:func:`_mpc_pass`) inside an active-set loop (``wd``: the stages' weights
    on the temperature, :func:`_mpc_pass`).

    Each stage's input is free, at a bound ``±umax`` (``act[j] = ±1``) or, on the abs model,
    holds one node group's current at zero (``act[j] = 2``, the group ``p`` with ``sig[j, p] =
    0``: the kink of ``|i|``); the other groups are planned with the sign ``sig[j, p] = ±1``.
    ``act`` and ``sig`` are the first guess (the previous plan shifted) and are updated in place
    after each pass, all stages at once (primal-dual active set):

    - a free input beyond a bound goes to that bound; a bound whose multiplier has the wrong
      sign (``g_j > 0`` at ``+umax``, ``< 0`` at ``−umax``) is released, and so is a kink stage
      whose law leaves the bounds;
    - a group current of the other sign than planned is held at zero (a free stage) or flipped;
      a group held at zero is released to the side its multiplier points to unless
      ``|g_j| ≤ pi_j |h_p|`` (the subgradient condition of ``pi_j Σ|s|``, ``pi_j`` the heat price).
      A group current ``s`` of the other sign is accepted when the plan's heat is off by little:
      by at most ``2 × sign_tol × (the largest group current)``, or by a cost ``2 |pi_j s| ≤
      cost_tol`` (with no price on the heat, e.g. ``Q1 = 0`` and no ageing, the sign is free).

    Returns ``(passes, converged, du0)``: converged when a pass changes nothing; ``du0`` is how
    much the first input moved in the last pass (inf after one pass). A group held at zero
    is released at most 4 times per call (then it stays at zero: a feasible, consistent plan
    whose heat is exact) and a sign flipped at most 4 times: this ends cycles.
    """
    h = U.size
    P = Gg.shape[0]
    changes = np.zeros((h, P), dtype=np.int64)
    releases = np.zeros(h, dtype=np.int64)
    it = 0
    converged = False
    tol = 1e-12 * umax
    for j in range(h):
        if act[j] == 2:
            for p in range(P):
                if sig[j, p] == 0.0:
                    for c in range(5):
                        Kh[j, c] = Gg[p, c] / hg[p]
                    Kh[j, 5] = 0.0
    u0_prev = np.nan
    du0 = np.inf
    while it < max_it:
        it += 1
        _heat_rows(plan_abs, e_lin, b_lin, Gg, hg, a4m1, sig, E, b)
        _mpc_pass(A0, B0, Qc, qc, R, Q1, E, b, Pf, pf, z0, umax, act, Kh, Ps, vs, Ks, fs, U, Z, g, pi, wd)
        du0 = abs(U[0] - u0_prev)
        u0_prev = U[0]
        changed = False
        stuck_bound = False
        for j in range(h):
            a = act[j]
            if a == 0 or a == 2:
                if U[j] > umax + tol or U[j] < -umax - tol:
                    if a == 2:  # the kink law leaves the bounds: the group takes the sign it has there
                        for p in range(P):
                            if sig[j, p] == 0.0:
                                sig[j, p] = 1.0 if hg[p] * (1.0 if U[j] > 0 else -1.0) > 0 else -1.0
                    act[j] = 1 if U[j] > 0 else -1
                    changed = True
            elif a * g[j] > 0.0:
                if releases[j] < LIM:
                    act[j] = 0
                    releases[j] += 1
                    changed = True
                else:
                    stuck_bound = True
        bad = stuck_bound
        if plan_abs:
            smax = 0.0
            for j in range(h):
                for p in range(P):
                    s = hg[p] * U[j]
                    for c in range(5):
                        s += Gg[p, c] * Z[j, c]
                    smax = max(smax, abs(s))
            stol = sign_tol * smax
            for j in range(h):
                a = act[j]
                for p in range(P):
                    sp = sig[j, p]
                    if sp == 0.0:  # held at zero: keep or release by the multiplier
                        if abs(g[j]) > pi[j] * abs(hg[p]):
                            if changes[j, p] < LIM:
                                up = g[j] < 0.0
                                sig[j, p] = 1.0 if (hg[p] > 0) == up else -1.0
                                act[j] = 0
                                changes[j, p] += 1
                                changed = True
                            else:
                                bad = True
                        continue
                    s = hg[p] * U[j]
                    for c in range(5):
                        s += Gg[p, c] * Z[j, c]
                    if s * sp < -stol and 2.0 * abs(pi[j] * s) > cost_tol:
                        if a == 0 and hg[p] != 0.0:
                            sig[j, p] = 0.0
                            act[j] = 2
                            a = 2
                            for c in range(5):
                                Kh[j, c] = Gg[p, c] / hg[p]
                            Kh[j, 5] = 0.0
                            changed = True
                        elif changes[j, p] < LIM:
                            sig[j, p] = -sp
                            changes[j, p] += 1
                            changed = True
                        else:
                            bad = True
        if not changed:
            converged = not bad
            break
    return it, converged, du0


@nb.njit(cache=True)
def reweighted_pass(A, B, Qx, qx, R, M, P_N, v_N, x0, Ps, vs, XU):  # pragma: no cover - compiled
    """Time-varying LQ tracker with a stage weight on ``w = [x; u]`` (the reweighted tail of
    :mod:`controllers.reweighted`), backward ``j = n−1 … 0`` then forward from ``x0``:

        ℓ_j = xᵀQx x − 2 qx_jᵀx + R u² + wᵀ M_j w,   x_{j+1} = A x_j + B u_j
        H_uu = R + M_j[u,u] + BᵀP_{j+1}B,   h_j = M_j[x,u] + AᵀP_{j+1}B
        u_j = −K_jᵀx + f_j,   K_j = h_j / H_uu,   f_j = Bᵀv_{j+1} / H_uu
        P_j = Qx + M_j[x,x] + AᵀP_{j+1}A − h_j K_jᵀ   (symmetrised)
        v_j = qx_j + Aᵀv_{j+1} − h_j f_j

    (value ``V_j(x) = xᵀP_j x − 2v_jᵀx + const``; ``n = M.shape[0]``). Writes ``Ps`` (n+1, 5, 5),
    ``vs`` (n+1, 5) (``j = n``: ``P_N``, ``v_N``) and the plan ``XU`` (n, 6) in place.
    """
    n = M.shape[0]
    m = A.shape[0]
    K = np.empty((n, m))
    f = np.empty(n)
    PA = np.empty((m, m))
    PB = np.empty(m)
    h = np.empty(m)
    for i in range(m):
        vs[n, i] = v_N[i]
        for c in range(m):
            Ps[n, i, c] = P_N[i, c]
    for j in range(n - 1, -1, -1):
        P1 = Ps[j + 1]
        v1 = vs[j + 1]
        for i in range(m):
            s = 0.0
            for l in range(m):
                s += P1[i, l] * B[l]
            PB[i] = s
            for c in range(m):
                s = 0.0
                for l in range(m):
                    s += P1[i, l] * A[l, c]
                PA[i, c] = s
        huu = R + M[j, m, m]
        btv = 0.0
        for l in range(m):
            huu += B[l] * PB[l]
            btv += B[l] * v1[l]
        for i in range(m):
            s = M[j, i, m]
            for l in range(m):
                s += A[l, i] * PB[l]
            h[i] = s
        for i in range(m):
            K[j, i] = h[i] / huu
        f[j] = btv / huu
        for i in range(m):
            s = qx[j, i] - h[i] * f[j]
            for l in range(m):
                s += A[l, i] * v1[l]
            vs[j, i] = s
        for i in range(m):
            for c in range(i, m):
                s = 0.5 * (Qx[i, c] + Qx[c, i]) + 0.5 * (M[j, i, c] + M[j, c, i]) - 0.5 * (h[i] * K[j, c] + h[c] * K[j, i])
                for l in range(m):
                    s += A[l, i] * PA[l, c]
                Ps[j, i, c] = s
                Ps[j, c, i] = s
    x = np.empty(m)
    xn = np.empty(m)
    for i in range(m):
        x[i] = x0[i]
    for j in range(n):
        u = f[j]
        for i in range(m):
            u -= K[j, i] * x[i]
            XU[j, i] = x[i]
        XU[j, m] = u
        for i in range(m):
            s = B[i] * u
            for c in range(m):
                s += A[i, c] * x[c]
            xn[i] = s
        for i in range(m):
            x[i] = xn[i]
