"""Private helpers of :mod:`controllers.optimal`: sparse assembly of the finite-horizon QP, the
dual certificate (weak duality from a reconstructed dual-feasible point), node groupings of the
``"abs"`` thermal quadrature, their sign-pattern cuts and their refinement.

Nothing here is public API; the equations are documented in :mod:`controllers.optimal`.

Variables of the QP (in this order), with the temperature in millikelvin (``d̃ = s·d``,
``s = D_SCALE = 1e3``; the increments ``Δd`` are ~1e-4 K, so in kelvin the heat rows are
six orders of magnitude below the plant rows):

    w = [x_0 … x_N (5 each), d̃_0 … d̃_N, u_0 … u_{N−1}, δ̃_0 … δ̃_{N−1}, t̃_g (one per group)]

``δ̃_k = Δd̃_k = d̃_{k+1} − d̃_k`` is a variable of its own, so that the degradation cost
``(Q1/s²) δ̃_k²`` is diagonal: written on ``d̃`` it is a path Laplacian whose conditioning grows
like ``N²`` (Clarabel stalls on it at ``N = 30000``). Constraints in Clarabel's form
``A w + σ = b``, ``σ ∈ {0}^{n_eq} × R_+^{n_in}``:

    x_0 = x0, d̃_0 = s d0                                         (6 rows)
    x_{k+1} − A1 x_k − (A2/s) d̃_k − B1 u_k = 0                   (5 rows per k)
    d̃_{k+1} − d̃_k − δ̃_k = 0                                      (1 row per k)
    "linear": δ̃_k − (A4 − 1) d̃_k − s A3 x_k − s B2 u_k = 0        (1 row per k)
    "abs":    δ̃_k − (A4 − 1) d̃_k − Σ_{g ∈ k} t̃_g = 0             (1 row per k)
    "abs":    ± s (G_g x_k + h_g u_k) − t̃_g ≤ 0                   (2 rows per group)
    ± u_k ≤ ū                                                     (2 rows per k)
    "abs":    s (G_c x_k + h_c u_k) − t̃_g ≤ 0                        (1 row per sign-pattern cut
                                                                  c of group g, :class:`Cuts`)

Insulation ageing (:func:`add_ageing`, only when the ageing enters the problem: ``Q_life > 0`` or
a life budget; otherwise the QP above is assembled and solved unchanged). New variables
``τ_0 … τ_{N−1}`` after ``t̃``, epigraphs of ``e^{c (d_{k+1} − ρ_k)}`` (``c = ln 2 / h``; ``ρ_k`` a
shift near the solution's temperature, so that ``τ_k ≈ 1``), each an exponential cone of
Clarabel, ``(ξ, η, ζ) ∈ K_exp ⇔ η e^{ξ/η} ≤ ζ, η > 0``, through the affine map ``σ = b − A w``:

    (c (d̃_{k+1}/s − ρ_k), 1, τ_k) ∈ K_exp     (3 rows per k: −c/s on d̃_{k+1}, b = −c ρ_k; b = 1;
                                              τ_k = 1 + σ_k/T: −1/T on σ_k, b = 1)
    objective += Σ_k ω dt (e^{c ρ_k} τ_k − 1) / scale     (ω = Q_life, or 0 in the budget form)
    budget:   (1/N) Σ_k e^{c ρ_k} σ_k / T ≤ (B/dt − Σ_k (e^{c ρ_k} − 1)) / N   (one row: Σ_k Δa_k ≤ B;
                                                                           a NonnegativeCone)

With a large ageing weight the variables are the excesses ``σ_k = T (τ_k − 1)``, ``T`` such that
the objective's weight on each is about :data:`AGEING_WEIGHT` (:func:`ageing_scale`; other scales
by :data:`controllers.optimal.AGEING_SCALES` when Clarabel fails): ``τ_k`` is within ~1e-3 of 1
near a solution, and a large weight on it ended in ``NumericalError`` on held-out episodes at
``Q_life`` 1e6-1e7, while scaling a small one ended in ``InsufficientProgress`` on others at 1e3-1e4.

The rows come after the QP's (zero cone, nonnegative cone, [budget row], exponential cones), so
the solver's multipliers of the QP's rows keep their places for :func:`certify`.
:func:`tangent_qp` gives the QP (no ``τ``, no cones) whose ageing term is the tangent of
``ω dt (e^{c d} − 1)`` at a point ``d̂``: a global under-estimator (the term is convex), so its
minimum is at most the true one, and :func:`certify` bounds it from below unchanged.

Long horizons (:mod:`controllers.optimal`): :func:`add_tail_value` puts a tail's value on the
final state of a truncated QP, :func:`priced_tail` and :func:`tail_rollout` are the tail's
tracker, and :func:`certify_point` builds the point (and sign multipliers) at which
:func:`certify` bounds the whole episode's QP from a simulated plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import scipy.sparse as sp

__all__ = [
    "COO",
    "Cuts",
    "D_SCALE",
    "Grouping",
    "QPData",
    "build_qp",
    "add_ageing",
    "add_tail_value",
    "ageing_price",
    "certify",
    "certify_point",
    "extend_grouping",
    "group_coefficients",
    "heat_temperatures",
    "node_currents",
    "passive_temperatures",
    "priced_tail",
    "tail_rollout",
    "refine_cuts",
    "refine_grouping",
    "tangent_qp",
    "uniform_grouping",
]

#: Temperature unit of the QP: millikelvin (d̃ = D_SCALE · d).
D_SCALE = 1e3
#: The largest mean weight of the objective on an ageing variable (:func:`ageing_scale`).
AGEING_WEIGHT = 1e-2


class COO:
    """Triplets ``(row, col, value)`` collected block by block, then one CSC matrix."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def add(self, r, c, v) -> None:
        r = np.asarray(r).ravel()
        self.rows.append(r)
        self.cols.append(np.broadcast_to(np.asarray(c).ravel(), r.shape))
        self.vals.append(np.broadcast_to(np.asarray(v, dtype=np.float64).ravel(), r.shape))

    def extend(self, rs, cs, vs) -> None:
        for r, c, v in zip(rs, cs, vs):
            self.add(r, c, v)

    def matrix(self, shape: tuple[int, int], factor: float = 1.0) -> sp.csc_matrix:
        """The CSC matrix (duplicates summed) of ``factor`` × the collected values."""
        M = sp.csc_matrix(
            (np.concatenate(self.vals) * factor, (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=shape,
        )
        M.sum_duplicates()
        return M


# ----------------------------------------------------------------------------- node groupings
@dataclass(frozen=True, eq=False)
class Grouping:
    """A partition, per sample ``k``, of the quadrature nodes ``0 … n_nodes−1`` into consecutive
    groups. Group ``g`` covers nodes ``start[g] ≤ j < stop[g]`` of sample ``k[g]``; groups are
    sorted by ``(k, start)``. Stored as boundary codes ``k·(n_nodes+1) + b`` (sorted, unique;
    every sample has the boundaries ``0`` and ``n_nodes``)."""

    codes: np.ndarray
    n_nodes: int
    N: int

    @property
    def _kb(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.n_nodes + 1
        return self.codes // m, self.codes % m

    def groups(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(k, start, stop)`` of every group, int64 arrays of length ``n_groups``."""
        k, b = self._kb
        same = k[1:] == k[:-1]
        return k[:-1][same], b[:-1][same], b[1:][same]

    @property
    def n_groups(self) -> int:
        return int(self.codes.size - self.N)

    def per_sample(self) -> np.ndarray:
        """Number of groups in each sample, shape (N,)."""
        k, _ = self._kb
        return np.bincount(k, minlength=self.N) - 1


def uniform_grouping(N: int, n_nodes: int, panels: int) -> Grouping:
    """``panels`` groups of (nearly) equal size in every sample (nested when ``panels`` divides
    ``n_nodes`` and the coarser count divides the finer one)."""
    b = (np.arange(panels + 1) * n_nodes) // panels
    b = np.unique(b)
    codes = (np.arange(N, dtype=np.int64)[:, None] * (n_nodes + 1) + b[None, :]).ravel()
    return Grouping(codes, int(n_nodes), int(N))


def group_coefficients(grouping: Grouping, ix: np.ndarray, iu: np.ndarray, iw: np.ndarray):
    """Signed heat of each group, ``g_g = G_g·x_k + h_g·u_k`` with ``G_g = Σ_{j∈g} iw_j ix_j``
    (n_groups, 5) and ``h_g = Σ_{j∈g} iw_j iu_j`` (n_groups,), by differences of cumulative sums
    over the nodes (see :func:`ema_env.model.abs_quadrature` for ``ix, iu, iw``)."""
    cx = np.zeros((ix.shape[1] + 1, 5))
    np.cumsum((ix * iw[None, :]).T, axis=0, out=cx[1:])
    cu = np.zeros(ix.shape[1] + 1)
    np.cumsum(iu * iw, out=cu[1:])
    k, start, stop = grouping.groups()
    return k, cx[stop] - cx[start], cu[stop] - cu[start]


def node_currents(X: np.ndarray, U: np.ndarray, ix: np.ndarray, iu: np.ndarray) -> np.ndarray:
    """``i_m`` at the quadrature nodes of samples with states ``X`` (n, 5) and inputs ``U`` (n,)."""
    return X @ ix + U[:, None] * iu[None, :]


def _costliest(est: np.ndarray, total: float, budget: float) -> np.ndarray:
    """Indices of the groups to refine, largest estimated cost ``est`` first, until the estimate of
    the groups left is below ``budget`` (``total = est.sum()``); only groups of positive cost."""
    order = np.argsort(est)[::-1]
    tail = total - np.cumsum(est[order])
    n = int(np.searchsorted(-tail, -budget)) + 1 if total > budget else 0
    chosen = order[: min(n, order.size)]
    return chosen[est[chosen] > 0.0]


def refine_grouping(
    grouping: Grouping,
    X: np.ndarray,
    U: np.ndarray,
    ix: np.ndarray,
    iu: np.ndarray,
    iw: np.ndarray,
    weight: np.ndarray,
    budget: float,
    pad: int = 2,
    chunk: int = 8192,
) -> tuple[Grouping, float, int]:
    """Split the groups whose relaxation slack matters at the plan ``(X, U)`` (N, 5), (N,).

    The slack of group ``g`` (sample ``k``) is ``Σ_{j∈g} iw_j |i_j| − |Σ_{j∈g} iw_j i_j| ≥ 0``:
    the heat the relaxation does not see. Its estimated cost is ``weight[k] · slack_g`` (the
    caller passes ``weight ≈ Q1 (2|Δd_k| + slack_k)``, the first-order change of ``Q1 Δd_k²``).
    Groups are split, largest estimated cost first, until the estimate of the groups left is
    below ``budget``: a split group gets boundaries at every sign change of the plan's current
    inside it and ``pad`` nodes either side of each (so that a crossing that moves by a few
    nodes at the next solve still costs little).

    Returns ``(new grouping, estimated cost of all slack, number of groups split)``.
    """
    k_g, start, stop = grouping.groups()
    n = ix.shape[1]
    N = grouping.N
    slack = np.zeros(k_g.size)
    # Per-sample cumulative |i| and i weighted by iw, in chunks of samples (N × n can be large),
    # only for the samples whose current changes sign (elsewhere every group's slack is zero).
    first = np.searchsorted(k_g, np.arange(N + 1))
    for c0 in range(0, N, chunk):
        c1 = min(N, c0 + chunk)
        I = node_currents(X[c0:c1], U[c0:c1], ix, iu)
        neg = np.signbit(I)
        mixed = np.flatnonzero(neg.any(axis=1) & ~neg.all(axis=1))
        if mixed.size == 0:
            continue
        Im = I[mixed]
        ca = np.zeros((mixed.size, n + 1))
        cs = np.zeros((mixed.size, n + 1))
        np.cumsum(np.abs(Im) * iw, axis=1, out=ca[:, 1:])
        np.cumsum(Im * iw, axis=1, out=cs[:, 1:])
        ks_m = mixed + c0
        counts = first[ks_m + 1] - first[ks_m]
        gidx = np.repeat(first[ks_m], counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        row = np.repeat(np.arange(mixed.size), counts)
        slack[gidx] = (ca[row, stop[gidx]] - ca[row, start[gidx]]) - np.abs(
            cs[row, stop[gidx]] - cs[row, start[gidx]]
        )
    slack = np.maximum(slack, 0.0)
    est = weight[k_g] * slack
    total = float(est.sum())
    chosen = _costliest(est, total, budget)
    if chosen.size == 0:
        return grouping, total, 0
    new_codes = [grouping.codes]
    m = n + 1
    ks = k_g[chosen]
    # sign changes of the plan's current between nodes j and j+1 inside each chosen group
    uk, inv = np.unique(ks, return_inverse=True)
    I = node_currents(X[uk], U[uk], ix, iu)
    sgn = np.signbit(I)
    change = sgn[:, 1:] != sgn[:, :-1]  # (n_samples, n − 1): boundary at j + 1
    rows, cols = np.nonzero(change)
    bnd = cols + 1
    # map each crossing to the chosen group of its sample that contains it (start < b < stop)
    gs = start[chosen]
    ge = stop[chosen]
    # sort chosen groups by (row, start) and look each crossing up
    key_g = inv.astype(np.int64) * m + gs
    og = np.argsort(key_g)
    key_c = rows.astype(np.int64) * m + bnd
    pos = np.searchsorted(key_g[og], key_c, side="right") - 1
    ok = pos >= 0
    gidx = og[np.clip(pos, 0, og.size - 1)]
    ok &= inv[gidx] == rows
    ok &= (gs[gidx] < bnd) & (bnd < ge[gidx])
    rows, bnd, gidx = rows[ok], bnd[ok], gidx[ok]
    kk = uk[rows].astype(np.int64)
    for off in range(-pad, pad + 1):
        b = np.clip(bnd + off, gs[gidx], ge[gidx])
        new_codes.append(kk * m + b)
    codes = np.unique(np.concatenate(new_codes))
    return Grouping(codes, n, N), total, int(chosen.size)


@dataclass(frozen=True, eq=False)
class Cuts:
    """Sign-pattern cuts of a grouping's groups: rows that see a current changing sign inside a
    group without splitting it.

    For group ``g`` (sample ``k``, nodes ``j ∈ g``) and any signs ``σ_j ∈ {−1, 1}``,
    ``Σ_{j∈g} iw_j |i_j| ≥ Σ_{j∈g} iw_j σ_j i_j = G_cᵀx_k + h_c u_k`` (``iw_j > 0``), so the row
    ``s (G_cᵀx_k + h_c u_k) − t̃_g ≤ 0`` keeps every true trajectory feasible at its own cost: the
    relaxation stays a lower bound of the model. With ``σ`` the signs of a plan's current the cut
    is exact at that plan, and near it misses only the heat of the nodes whose sign flipped
    (those next to a zero crossing, whose current is small): a group's ± rows are the two cuts
    ``σ ≡ ±1``. ``group`` (n,) indexes the grouping's groups, ``G`` (n, 5), ``h`` (n,)."""

    group: np.ndarray
    G: np.ndarray
    h: np.ndarray

    @property
    def n(self) -> int:
        return int(self.group.size)

    @staticmethod
    def none() -> Cuts:
        """No cut."""
        return Cuts(np.zeros(0, dtype=np.int64), np.zeros((0, 5)), np.zeros(0))


def refine_cuts(
    grouping: Grouping,
    cuts: Cuts,
    X: np.ndarray,
    U: np.ndarray,
    ix: np.ndarray,
    iu: np.ndarray,
    iw: np.ndarray,
    weight: np.ndarray,
    budget: float,
    chunk: int = 2048,
) -> tuple[Cuts, float, int]:
    """Add the plan's sign-pattern cut (:class:`Cuts`) to the groups whose slack matters at the
    plan ``(X, U)`` (N, 5), (N,), as :func:`refine_grouping` splits them.

    The slack of group ``g`` is its heat at the plan, ``Σ_{j∈g} iw_j |i_j|``, less the relaxation's,
    ``max(|G_gᵀx_k + h_g u_k|, the group's cuts at the plan)``; its estimated cost
    ``weight[k] · slack_g``. Cuts are added, largest estimated cost first, until the estimate of
    the groups left is below ``budget``.

    Returns ``(cuts with the new ones, estimated cost of all slack, number of cuts added)``.
    """
    k_g, start, stop = grouping.groups()
    _, G, h = group_coefficients(grouping, ix, iu, iw)
    N, n = grouping.N, ix.shape[1]
    relaxed = np.abs(np.einsum("gj,gj->g", G, X[k_g]) + h * U[k_g])
    if cuts.n:
        kc = k_g[cuts.group]
        np.maximum.at(relaxed, cuts.group, np.einsum("cj,cj->c", cuts.G, X[kc]) + cuts.h * U[kc])
    true = np.empty(k_g.size)
    first = np.searchsorted(k_g, np.arange(N + 1))
    ca = np.zeros((min(chunk, N), n + 1))
    for c0 in range(0, N, chunk):
        c1 = min(N, c0 + chunk)
        np.cumsum(np.abs(node_currents(X[c0:c1], U[c0:c1], ix, iu)) * iw, axis=1, out=ca[: c1 - c0, 1:])
        g0, g1 = first[c0], first[c1]
        row = k_g[g0:g1] - c0
        true[g0:g1] = ca[row, stop[g0:g1]] - ca[row, start[g0:g1]]
    slack = np.maximum(true - relaxed, 0.0)
    est = weight[k_g] * slack
    total = float(est.sum())
    chosen = np.sort(_costliest(est, total, budget))
    if chosen.size == 0:
        return cuts, total, 0
    # the plan's signs inside each chosen group (zero counts as positive; outside the group: 0)
    I = node_currents(X[k_g[chosen]], U[k_g[chosen]], ix, iu)
    j = np.arange(n)
    inside = (j[None, :] >= start[chosen, None]) & (j[None, :] < stop[chosen, None])
    sw = np.where(I < 0.0, -1.0, 1.0) * inside * iw[None, :]
    new = Cuts(np.concatenate([cuts.group, chosen]), np.vstack([cuts.G, sw @ ix.T]),
               np.concatenate([cuts.h, sw @ iu]))
    return new, total, int(chosen.size)


@nb.njit(cache=True)
def _plant_rollout(A1, B1, x0, U, X):  # pragma: no cover - compiled
    """``X[0] = x0``, ``X[k+1] = A1 X[k] + B1 U[k]``."""
    n = x0.size
    for i in range(n):
        X[0, i] = x0[i]
    for k in range(U.size):
        for i in range(n):
            acc = B1[i] * U[k]
            for j in range(n):
                acc += A1[i, j] * X[k, j]
            X[k + 1, i] = acc


@nb.njit(cache=True)
def _lq_rollout(A, B, K, f, z0, u_max, Z, U):  # pragma: no cover - compiled
    """Closed loop ``u_k = clip(−K_k z_k + f_k, ±u_max)``, ``z_{k+1} = A z_k + B u_k``."""
    n = z0.size
    for i in range(n):
        Z[0, i] = z0[i]
    for k in range(U.size):
        u = f[k]
        for j in range(n):
            u -= K[k, j] * Z[k, j]
        if u > u_max:
            u = u_max
        elif u < -u_max:
            u = -u_max
        U[k] = u
        for i in range(n):
            acc = B[i] * u
            for j in range(n):
                acc += A[i, j] * Z[k, j]
            Z[k + 1, i] = acc


@nb.njit(cache=True)
def _heat_rollout(a4, d0, heat, d):  # pragma: no cover - compiled
    """``d[0] = d0``, ``d[k+1] = a4·d[k] + heat[k]`` (the env's order of operations)."""
    d[0] = d0
    for k in range(heat.size):
        d[k + 1] = a4 * d[k] + heat[k]


def heat_temperatures(d0: float, a4: float, heat: np.ndarray) -> np.ndarray:
    """``d_0 … d_n`` of the ``"abs"`` winding from ``d_0`` with the samples' heat ``heat`` (n,) (K):
    ``d_{k+1} = A4 d_k + heat_k``, in the env's order of operations (compiled)."""
    heat = np.ascontiguousarray(heat, dtype=np.float64)
    d = np.empty(heat.size + 1)
    _heat_rollout(float(a4), float(d0), heat, d)
    return d


def lq_rollout(model, design, z0: np.ndarray, u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The clipped closed loop of an :class:`controllers.exact.LQDesign` on the linear model."""
    N = design.N
    Z = np.empty((N + 1, 6))
    U = np.empty(N)
    K = np.ascontiguousarray(design.K[:, 0, :]) if design.K.shape[0] == N else np.repeat(design.K[:, 0, :], N, 0)
    _lq_rollout(np.ascontiguousarray(model.A), np.ascontiguousarray(model.B[:, 0]), K,
                np.ascontiguousarray(design.f[:, 0]), np.asarray(z0, dtype=np.float64), float(u_max), Z, U)
    return Z, U


def fast_states(model, U: np.ndarray, z0: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """States of the inputs ``U`` on the env's model without a per-step Python loop: the plant
    part by a compiled recursion, the ``"abs"`` heat of all samples by batched calls of
    ``model.step`` (in chunks), then ``d`` by a compiled recursion. Equal to the step-by-step
    simulation up to round-off (the order of the BLAS sums differs)."""
    N = U.size
    Z = np.empty((N + 1, 6))
    if model.thermal_model == "linear" or np.any(model.A2 != 0.0):
        for k in range(N):  # general (A2 ≠ 0 couples d into x): plain loop
            Z[k + 1] = model.step(Z[k] if k else np.asarray(z0, dtype=np.float64), float(U[k]))
        Z[0] = z0
        return Z
    X = np.empty((N + 1, 5))
    _plant_rollout(np.ascontiguousarray(model.A1), np.ascontiguousarray(model.B1[:, 0]),
                   np.asarray(z0[:5], dtype=np.float64), np.ascontiguousarray(U, dtype=np.float64), X)
    heat = np.empty(N)
    W = np.zeros((min(chunk, N), 6))
    for c0 in range(0, N, chunk):
        c1 = min(N, c0 + chunk)
        W[: c1 - c0, :5] = X[c0:c1]
        heat[c0:c1] = model.step(W[: c1 - c0], U[c0:c1])[:, 5]  # d = 0 in W: the heat alone
    Z[:, :5] = X
    Z[:, 5] = heat_temperatures(float(z0[5]), float(model.A4[0, 0]), heat)
    return Z


# ----------------------------------------------------------------------------- assembly
@dataclass(eq=False)
class QPData:
    """The assembled QP (Clarabel form ``min ½wᵀPw + qᵀw + const``) and its layout."""

    P: sp.csc_matrix  # full symmetric (the solver gets its upper triangle)
    q: np.ndarray
    const: float
    A: sp.csc_matrix | None  # None: not assembled (build_qp(..., constraints=False))
    b: np.ndarray
    n_eq: int
    n_in: int
    N: int
    abs_model: bool
    # layout: offsets of x, d̃, u, δ̃, t̃ in w
    ox: int
    od: int
    ou: int
    oe: int
    ot: int
    # pieces the certificate needs
    A1: np.ndarray
    A2: np.ndarray
    A3: np.ndarray
    A4: float
    B1: np.ndarray
    B2: float
    z0: np.ndarray
    u_max: float
    scale: float  # objective divided by this
    group_k: np.ndarray | None = None
    G: np.ndarray | None = None
    h: np.ndarray | None = None
    # sign-pattern cuts (:class:`Cuts`): their group, coefficients; rows after the input bounds
    cut_group: np.ndarray | None = None
    cut_G: np.ndarray | None = None
    cut_h: np.ndarray | None = None
    # insulation ageing (add_ageing): offset of τ in w (None: no ageing variables), the QP without
    # them, the budget row (0 or 1 row after the QP's) and the exponential cones (one per k)
    otau: int | None = None
    base: QPData | None = None
    n_budget: int = 0
    n_exp: int = 0
    t_scale: float = 1.0

    @property
    def n_var(self) -> int:
        return int(self.q.size)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(X (N+1, 5), d (N+1,) in K, U (N,), t (n_groups,) in K)`` from a solution vector."""
        N = self.N
        X = w[self.ox : self.od].reshape(N + 1, 5)
        d = w[self.od : self.ou] / D_SCALE
        U = w[self.ou : self.oe]
        t = w[self.ot : self.otau] / D_SCALE
        return X, d, U, t



def build_qp(
    model,
    weights,
    reference: np.ndarray,
    z0: np.ndarray,
    terminal: bool,
    u_max: float,
    scale: float,
    grouping: Grouping | None,
    quad: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    cuts: Cuts | None = None,
    constraints: bool = True,
) -> QPData:
    """Assemble the QP of the module docstring (``grouping``/``quad`` for ``"abs"``, else None;
    ``cuts``: sign-pattern cuts of ``grouping``'s groups, one row each after the input bounds;
    ``constraints=False``: ``A`` is not assembled (None), the objective and the layout are all that
    :func:`certify` and :func:`certify_point` read).

    ``reference``: (N + 1,) (zeros for ``task="regulate"``); ``scale``: the objective is divided
    by it (a rough size of the optimal cost, so the solver sees an O(1) objective).
    """
    s = D_SCALE
    N = reference.size - 1
    abs_model = grouping is not None
    A1 = np.array(model.A1)
    A2 = np.array(model.A2)[:, 0]
    A3 = np.array(model.A3)[0]
    A4 = float(model.A4[0, 0])
    B1 = np.array(model.B1)[:, 0]
    B2 = float(model.B2[0, 0])
    if abs_model:
        A2 = np.zeros(5)
    ox, od = 0, 5 * (N + 1)
    ou = od + N + 1
    oe = ou + N
    ot = oe + N
    if abs_model:
        gk, G, h = group_coefficients(grouping, *quad)
        nG = gk.size
    else:
        gk = G = h = None
        nG = 0
    nvar = ot + nG
    ks = np.arange(N)

    # ---- objective: Σ_k U_k (+ Φ_N), divided by `scale`
    Qw, Rw, Q1w = weights.Q, float(weights.R[0, 0]), float(weights.Q1[0, 0])
    Sw, PNw = weights.S_N, float(weights.P_N[0, 0])
    coo = COO()
    q = np.zeros(nvar)
    const = 0.0
    if weights.task == "track":
        qv, sv = float(Qw[0, 0]), float(Sw[0, 0])
        th = ox + 5 * ks + 3
        coo.add(th, th, np.full(N, 2.0 * qv))
        q[th] = -2.0 * qv * reference[:N]
        const += qv * float(reference[:N] @ reference[:N])
        if terminal:
            thN = ox + 5 * N + 3
            coo.add(np.array([thN]), np.array([thN]), np.array([2.0 * sv]))
            q[thN] += -2.0 * sv * reference[N]
            const += sv * float(reference[N]) ** 2
    else:
        ii, jj = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
        base = ox + 5 * ks[:, None, None]
        coo.add((base + ii).ravel(), (base + jj).ravel(), np.tile(2.0 * Qw.ravel(), N))
        if terminal:
            coo.add((ox + 5 * N + ii).ravel(), (ox + 5 * N + jj).ravel(), 2.0 * Sw.ravel())
    coo.add(ou + ks, ou + ks, np.full(N, 2.0 * Rw))
    if Q1w != 0.0:
        coo.add(oe + ks, oe + ks, np.full(N, 2.0 * Q1w / s**2))
    if terminal and PNw != 0.0:
        e_idx = np.concatenate([ox + 5 * N + np.arange(5), [od + N]])
        e_val = np.concatenate([A3, [(A4 - 1.0) / s]])
        coo.add(np.repeat(e_idx, 6), np.tile(e_idx, 6), 2.0 * PNw * np.outer(e_val, e_val).ravel())
    P = coo.matrix((nvar, nvar), 1.0 / scale)
    P.eliminate_zeros()
    q /= scale
    const /= scale

    # ---- constraints: rows 0-5 initial state, then 7 rows per k (5 plant, integrator, heat)
    coo = COO()
    coo.add(np.arange(6), np.concatenate([ox + np.arange(5), [od]]), np.ones(6))
    n_eq = 6 + 7 * N
    b_eq = np.zeros(n_eq)
    b_eq[:5] = z0[:5]
    b_eq[5] = s * z0[5]
    r_x = 6 + 7 * ks[:, None] + np.arange(5)[None, :]  # (N, 5)
    coo.add(r_x.ravel(), (ox + 5 * (ks[:, None] + 1) + np.arange(5)).ravel(), np.ones(5 * N))
    ri = np.repeat(r_x[:, :, None], 5, axis=2)  # (N, 5, 5)
    ci = np.broadcast_to(ox + 5 * ks[:, None, None] + np.arange(5)[None, None, :], ri.shape)
    nz = A1 != 0.0
    coo.add(ri[:, nz].ravel(), ci[:, nz].ravel(), np.tile(-A1[nz], N))
    for i in np.flatnonzero(A2):
        coo.add(r_x[:, i], od + ks, np.full(N, -A2[i] / s))
    for i in np.flatnonzero(B1):
        coo.add(r_x[:, i], ou + ks, np.full(N, -B1[i]))
    r_i = 6 + 7 * ks + 5  # d̃_{k+1} − d̃_k − δ̃_k = 0
    coo.extend([r_i, r_i, r_i], [od + ks + 1, od + ks, oe + ks], [np.ones(N), -np.ones(N), -np.ones(N)])
    r_h = r_i + 1  # δ̃_k − (A4 − 1) d̃_k − heat_k = 0
    coo.extend([r_h], [oe + ks], [np.ones(N)])
    if A4 != 1.0:
        coo.add(r_h, od + ks, np.full(N, -(A4 - 1.0)))
    if not abs_model:
        for j in np.flatnonzero(A3):
            coo.add(r_h, ox + 5 * ks + j, np.full(N, -s * A3[j]))
        if B2 != 0.0:
            coo.add(r_h, ou + ks, np.full(N, -s * B2))
        b_in = np.full(2 * N, u_max)
        n_in = 2 * N
        r_u = n_eq + 2 * ks
    else:
        gidx = np.arange(nG)
        coo.add(r_h[gk], ot + gidx, -np.ones(nG))
        rp = n_eq + 2 * gidx
        rm = rp + 1
        for sign, rr in ((1.0, rp), (-1.0, rm)):
            for j in range(5):
                nzj = G[:, j] != 0.0
                coo.add(rr[nzj], ox + 5 * gk[nzj] + j, sign * s * G[nzj, j])
            nzu = h != 0.0
            coo.add(rr[nzu], ou + gk[nzu], sign * s * h[nzu])
            coo.add(rr, ot + gidx, -np.ones(nG))
        r_u = n_eq + 2 * nG + 2 * ks
        n_in = 2 * nG + 2 * N
        b_in = np.concatenate([np.zeros(2 * nG), np.full(2 * N, u_max)])
    coo.extend([r_u, r_u + 1], [ou + ks, ou + ks], [np.ones(N), -np.ones(N)])
    cg = cG = ch = None
    if cuts is not None and cuts.n:
        if not abs_model:
            raise ValueError("sign-pattern cuts need the 'abs' grouping")
        cg, cG, ch = cuts.group, cuts.G, cuts.h
        nC = cg.size
        r_c = n_eq + n_in + np.arange(nC)
        kc = gk[cg]
        for j in range(5):
            nzj = cG[:, j] != 0.0
            coo.add(r_c[nzj], ox + 5 * kc[nzj] + j, s * cG[nzj, j])
        coo.add(r_c, ou + kc, s * ch)
        coo.add(r_c, ot + cg, -np.ones(nC))
        n_in += nC
        b_in = np.concatenate([b_in, np.zeros(nC)])
    A = coo.matrix((n_eq + n_in, nvar)) if constraints else None
    b = np.concatenate([b_eq, b_in])
    return QPData(
        P=P, q=q, const=const, A=A, b=b, n_eq=n_eq, n_in=n_in, N=N, abs_model=abs_model,
        ox=ox, od=od, ou=ou, oe=oe, ot=ot, A1=A1, A2=A2, A3=A3, A4=A4, B1=B1, B2=B2,
        z0=np.array(z0, dtype=np.float64), u_max=float(u_max), scale=float(scale),
        group_k=gk, G=G, h=h, cut_group=cg, cut_G=cG, cut_h=ch,
    )


# ----------------------------------------------------------------------------- long horizons
def add_tail_value(qp: QPData, P0: np.ndarray, v0: np.ndarray, d_price: float) -> QPData:
    """The QP of ``qp`` with ``x_Nᵀ P0 x_N − 2 v0ᵀ x_N + d_price · d_N`` (natural units; ``P0`` (5, 5)
    positive semidefinite) added on its final state: the value of the steps after a truncated
    horizon (:mod:`controllers.optimal`, "Long horizons")."""
    ix = qp.ox + 5 * qp.N + np.arange(5)
    T = sp.csc_matrix((np.ravel(2.0 * np.asarray(P0)) / qp.scale, (np.repeat(ix, 5), np.tile(ix, 5))),
                      shape=qp.P.shape)
    q = qp.q.copy()
    q[ix] -= 2.0 * np.asarray(v0) / qp.scale
    q[qp.od + qp.N] += d_price / (D_SCALE * qp.scale)
    return QPData(**{**qp.__dict__, "P": (qp.P + T).tocsc(), "q": q})


@nb.njit(cache=True)
def _priced_feedforward(A, B, K, Minv, q, sl, v_N, f):  # pragma: no cover - compiled
    """Feed-forward of the LQ tracker with a stage term ``2 sl_k u`` besides ``−2 q_kᵀx``
    (gains ``K_k`` (n, 5) and ``M_k⁻¹`` (n,) of the Riccati recursion, which the linear terms do
    not change): ``f_k = M_k⁻¹ (Bᵀv_{k+1} − sl_k)``, ``v_k = q_k + K_kᵀ sl_k + (A − B K_k)ᵀ v_{k+1}``;
    returns ``v_0``."""
    n = q.shape[0]
    m = A.shape[0]
    v = v_N.copy()
    vn = np.empty(m)
    for k in range(n - 1, -1, -1):
        bv = 0.0
        for i in range(m):
            bv += B[i] * v[i]
        f[k] = Minv[k] * (bv - sl[k])
        for i in range(m):
            acc = q[k, i] + K[k, i] * sl[k]
            for j in range(m):
                acc += (A[j, i] - B[j] * K[k, i]) * v[j]
            vn[i] = acc
        for i in range(m):
            v[i] = vn[i]
    return v


def priced_tail(A1: np.ndarray, B1: np.ndarray, gains, q: np.ndarray, v_N: np.ndarray, price: np.ndarray,
                sign: np.ndarray, G: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The plant's LQ tracker on a tail of ``n`` steps whose heat ``sign_k (Gᵀx_k + h u_k)`` (the
    sample's signed heat, one node group, at the signs of a plan) is priced ``price_k`` per K.

    ``gains``: :func:`controllers.exact.riccati_gains` of the plant's tracking problem (``K``,
    ``L`` (n, 1, 5), ``P_0``); ``q`` (n, 5), ``v_N`` (5,): its tracking terms
    (:func:`controllers.problem.tracking_terms`). Returns ``v_0`` (5,) (the value is
    ``xᵀP_0x − 2v_0ᵀx + const``) and the feed-forward ``f`` (n,) of ``u_k = −K_k x_k + f_k``.
    """
    K, L, _ = gains
    B = np.ascontiguousarray(B1, dtype=np.float64)
    Kk = np.ascontiguousarray(K[:, 0, :])
    Minv = (L[:, 0, :] @ B) / float(B @ B)  # L = M⁻¹Bᵀ
    ps = np.asarray(price, dtype=np.float64) * np.asarray(sign, dtype=np.float64)
    qk = np.ascontiguousarray(q - 0.5 * ps[:, None] * np.asarray(G)[None, :])
    f = np.empty(q.shape[0])
    v0 = _priced_feedforward(np.ascontiguousarray(A1, dtype=np.float64), B, Kk, np.ascontiguousarray(Minv), qk,
                             np.ascontiguousarray(0.5 * ps * h), np.array(v_N, dtype=np.float64), f)
    return v0, f


def tail_rollout(A1: np.ndarray, B1: np.ndarray, gains, f: np.ndarray, x0: np.ndarray, u_max: float) -> np.ndarray:
    """Inputs of the clipped closed loop ``u_k = clip(−K_k x_k + f_k, ±u_max)`` on the plant from ``x0``."""
    K = np.ascontiguousarray(gains[0][:, 0, :])
    X = np.empty((f.size + 1, 5))
    U = np.empty(f.size)
    _lq_rollout(np.ascontiguousarray(A1, dtype=np.float64), np.ascontiguousarray(B1, dtype=np.float64), K,
                np.ascontiguousarray(f, dtype=np.float64), np.asarray(x0, dtype=np.float64), float(u_max), X, U)
    return U


def extend_grouping(grouping: Grouping, N: int) -> Grouping:
    """``grouping`` on its samples, then one group per sample up to ``N``."""
    if N <= grouping.N:
        return grouping
    m = grouping.n_nodes + 1
    extra = np.arange(grouping.N, N, dtype=np.int64)[:, None] * m + np.array([0, grouping.n_nodes])[None, :]
    return Grouping(np.concatenate([grouping.codes, extra.ravel()]), grouping.n_nodes, int(N))


def certify_point(qp: QPData, Z: np.ndarray, u: np.ndarray, z_head: np.ndarray, head_groups: int,
                  head_eq: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A primal point of ``qp`` (no ageing variables) from a simulated plan (``Z`` (N+1, 6),
    ``u`` (N,)): its plant states and inputs, ``t̃_g = s|G_g x_k + h_g u_k|`` and the temperatures
    of the relaxation's recursion; and sign multipliers for :func:`certify`: the solver's dual
    ``z_head`` (rows from ``head_eq``) for the first ``head_groups`` groups where the group's heat
    is below 1e-9 K (a kink: the solver's multiplier in ``[−c, c]``), elsewhere the sign of the
    heat (the multiplier of ``|·|`` off its kink). Returns ``(w, z, d)``, ``d`` (N+1,) in K."""
    N, s = qp.N, D_SCALE
    gk = qp.group_k
    gval = np.einsum("gj,gj->g", qp.G, Z[gk, :5]) + qp.h * u[gk]
    t = np.abs(gval)
    d = heat_temperatures(float(qp.z0[5]), qp.A4, np.bincount(gk, weights=t, minlength=N))
    w = np.zeros(qp.n_var)
    w[qp.ox : qp.od] = Z[:, :5].ravel()
    w[qp.od : qp.ou] = s * d
    w[qp.ou : qp.oe] = u
    w[qp.oe : qp.ot] = s * np.diff(d)
    w[qp.ot :] = s * t
    zp = np.where(gval > 0.0, np.inf, 0.0)
    zm = np.where(gval < 0.0, np.inf, 0.0)
    kink = np.flatnonzero(t[:head_groups] < 1e-9)
    zp[kink] = z_head[head_eq + 2 * kink]
    zm[kink] = z_head[head_eq + 2 * kink + 1]
    z = np.zeros(qp.n_eq + qp.n_in)
    z[qp.n_eq : qp.n_eq + 2 * gk.size : 2] = zp
    z[qp.n_eq + 1 : qp.n_eq + 2 * gk.size : 2] = zm
    return w, z, d


# ----------------------------------------------------------------------------- insulation ageing
def ageing_scale(qp: QPData, q_life: float, dt: float, d_ref: np.ndarray, c: float) -> float:
    """The scale ``T`` of the ageing's variables (module docstring): 1 while the objective's weight on
    ``τ_k``, ``Q_life dt e^{c ρ_k} / scale``, is at most :data:`AGEING_WEIGHT` (on average), else the
    factor that brings the weight on ``σ_k`` to it."""
    weight = q_life * dt * float(np.mean(np.exp(c * np.asarray(d_ref, dtype=np.float64)))) / qp.scale
    return max(1.0, weight / AGEING_WEIGHT)


def add_ageing(qp: QPData, q_life: float, dt: float, c: float, budget: float | None,
               d_ref: np.ndarray | None = None, t_scale: float | None = None) -> QPData:
    """The problem of ``qp`` with the ageing variables, cones and (``budget`` not None) the budget
    row of the module docstring; ``q_life`` (≥ 0) weighs ``Σ_k dt (τ_k − 1)`` in the objective.

    ``d_ref`` (N,) K, optional: temperatures near the solution's ``d_1 … d_N``; the cones are then
    written on ``τ_k ≥ e^{c (d_{k+1} − d_ref,k)}`` (``τ_k ≈ 1``: better scaled for the solver)
    with ``e^{c d_ref,k}`` on ``τ_k`` in the objective and the budget row: the same problem.
    ``t_scale``: ``T`` of the variables ``σ_k = T (τ_k − 1)`` (1: ``τ_k`` itself); default
    :func:`ageing_scale`."""
    N, n, s = qp.N, qp.n_var, D_SCALE
    m = qp.A.shape[0]
    ks = np.arange(N)
    ref = np.zeros(N) if d_ref is None else np.asarray(d_ref, dtype=np.float64)
    gain = np.exp(c * ref)
    P = sp.csc_matrix((qp.P.data, qp.P.indices, np.concatenate([qp.P.indptr, np.full(N, qp.P.indptr[-1])])),
                      shape=(n + N, n + N))
    S = ageing_scale(qp, q_life, dt, ref, c) if t_scale is None else float(t_scale)
    # τ_k itself (S = 1), or σ_k = S (τ_k − 1)
    shift = 0.0 if S == 1.0 else 1.0
    q = np.concatenate([qp.q, q_life * dt * gain / (qp.scale * S)])
    const = qp.const - q_life * dt * N / qp.scale + shift * q_life * dt * float(np.sum(gain)) / qp.scale
    A = qp.A.tocoo()
    rows, cols, vals = [A.row], [A.col], [A.data]
    b_extra = []
    r0 = m
    n_budget = 0
    if budget is not None:
        rows.append(np.full(N, r0))
        cols.append(n + ks)
        vals.append(gain / (N * S))
        rhs = 1.0 + budget / (N * dt) if S == 1.0 else (budget / dt - float(np.sum(np.expm1(c * ref)))) / N
        b_extra.append(np.array([rhs]))
        r0 += 1
        n_budget = 1
    re = r0 + 3 * ks
    rows += [re, re + 2]
    cols += [qp.od + ks + 1, n + ks]
    vals += [np.full(N, -c / s), np.full(N, -1.0 / S)]
    be = np.zeros((N, 3))
    be[:, 0] = -c * ref
    be[:, 1] = 1.0
    be[:, 2] = shift
    b_extra.append(be.ravel())
    A2 = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(r0 + 3 * N, n + N))
    fields = {**qp.__dict__, "P": P, "q": q, "const": const, "A": A2, "b": np.concatenate([qp.b, *b_extra]),
              "otau": n, "base": qp, "n_budget": n_budget, "n_exp": N, "t_scale": S}
    return QPData(**fields)


def tangent_qp(qp: QPData, d_hat: np.ndarray, weight: float, dt: float, c: float) -> QPData:
    """The QP of ``qp.base`` (``qp`` itself if it has no ageing variables) with the tangent of
    ``weight · Σ_k dt (e^{c d_{k+1}} − 1)`` at ``d̂_1 … d̂_N`` (K, the QP's temperatures) added:
    ``f(d̂) + f′(d̂)(d̃ − s d̂)/s`` on the column of ``d̃_{k+1}``, a lower bound of the term everywhere."""
    base = qp.base if qp.base is not None else qp
    N, s = base.N, D_SCALE
    e = np.exp(c * d_hat)
    f = weight * dt * np.expm1(c * d_hat) / base.scale
    g = weight * dt * c * e / base.scale  # df/dd (K⁻¹)
    q = base.q.copy()
    q[base.od + 1 : base.od + 1 + N] += g / s
    const = base.const + float(np.sum(f - g * d_hat))
    return QPData(**{**base.__dict__, "q": q, "const": const})


def passive_temperatures(d0: float, a4: float, n: int) -> np.ndarray:
    """``d_1 … d_n`` of the winding without heat from ``d_0``: ``A4^j d_0``. On ``"abs"`` heat is never
    negative, so every trajectory's temperatures are at least these (``A4 > 0``)."""
    return float(d0) * float(a4) ** np.arange(1, int(n) + 1, dtype=np.float64)


def ageing_price(d_next: np.ndarray, a4: float, weight: float, dt: float, c: float) -> np.ndarray:
    """The marginal cost of heat added at step ``k`` through the ageing of all later steps,
    ``p_k = Σ_{j ≥ k} A4^{j−k} · weight · dt · c · e^{c d_{j+1}}`` (per K), ``d_next = d_1 … d_N``."""
    g = weight * dt * c * np.exp(c * np.asarray(d_next, dtype=np.float64))
    return backward(np.array([[a4]]), g[:, None])[:, 0]


# ----------------------------------------------------------------------------- certificate
@nb.njit(cache=True)
def _backward(M, W, Z):  # pragma: no cover - compiled
    """``Z[N−1] = W[N−1]``, ``Z[j] = Mᵀ Z[j+1] + W[j]`` for ``j = N−2 … 0`` (Z, W: (N, n))."""
    N, n = W.shape
    for i in range(n):
        Z[N - 1, i] = W[N - 1, i]
    for j in range(N - 2, -1, -1):
        for i in range(n):
            acc = W[j, i]
            for l in range(n):
                acc += M[l, i] * Z[j + 1, l]
            Z[j, i] = acc


def backward(M: np.ndarray, W: np.ndarray) -> np.ndarray:
    """The backward recursion of :func:`_backward` (compiled)."""
    Z = np.empty_like(W)
    _backward(np.ascontiguousarray(M, dtype=np.float64), np.ascontiguousarray(W, dtype=np.float64), Z)
    return Z


def objective(qp: QPData, w: np.ndarray) -> float:
    """``½wᵀPw + qᵀw + const`` of the scaled QP, evaluated here (not by the solver)."""
    return float(0.5 * w @ (qp.P @ w) + qp.q @ w + qp.const)


def _input_part(qp: QPData, w: np.ndarray, rho: np.ndarray) -> float:
    """Dual contribution of the input columns, chosen optimally: ``P`` is diagonal on ``u``
    (``p_k = 2R/scale``, no cross terms), so with the costate part ``ρ_k`` of the ``u`` column
    the best ``ŵ_{u,k}`` and bound multipliers give ``min_{|u| ≤ ū} ½ p_k u² − ρ_k u`` exactly:
    ``ŵ_{u,k} = clip(ρ_k/p_k, ±ū)``, ``β_k = |ρ_k − p_k ŵ_{u,k}|`` (the box pays ``ū β_k``)."""
    p = qp.P.diagonal()[qp.ou : qp.oe]
    wu = np.clip(rho / p, -qp.u_max, qp.u_max)
    beta = np.abs(rho - p * wu)
    return float(-0.5 * (p * wu) @ wu - qp.u_max * beta.sum())


def certify(qp: QPData, w: np.ndarray, z: np.ndarray | None, ub_scaled: float, q1: float) -> dict:
    """A dual-feasible point of the scaled QP rebuilt from the primal ``w`` (and, for ``"abs"``,
    the sign multipliers in the solver's dual ``z``), and its dual objective: by weak duality a
    lower bound of the QP minimum whatever the accuracy of ``w`` and ``z``.

    Clarabel's dual of ``min ½wᵀPw + qᵀw s.t. Aw + σ = b, σ ∈ K`` is
    ``max −½ŵᵀPŵ − bᵀy s.t. Pŵ + q + Aᵀy = 0, y ∈ K*``; any ``(ŵ, y)`` satisfying it gives a
    bound. With ``ŵ = w`` and ``v = Pw + q``, ``Aᵀy = −v`` is solved here for ``y`` column by
    column, exactly up to round-off, by backward recursions: the costates ``λ_k`` (plant rows),
    ``κ_k`` (integrator rows) and ``η_k = κ_k − v_{δ,k}`` (heat rows)

        λ_{k−1} = A1ᵀλ_k + s A3ᵀη_k − s G_kᵀν_k − v_{x,k},   λ_{N−1} = −v_{x,N}
        κ_{k−1} = A4 κ_k + A2ᵀλ_k/s − (A4 − 1) v_{δ,k} − v_{d,k},   κ_{N−1} = −v_{d,N}

    (``"linear"``: ``G = 0``; ``"abs"``: ``A3 = A2 = 0`` there), the group multipliers
    ``μ±_g = (c_k ± ν_g)/2 ≥ 0`` with ``c_k = −η_k`` and ``ν_g`` the solver's ``μ+ − μ−`` clipped
    to ``[−c_k, c_k]``, the initial-state multipliers from the columns of ``x_0, d̃_0``, and the
    input part from the ``u`` columns by :func:`_input_part` (always feasible). A group with cuts
    (:class:`Cuts`) takes the solver's multipliers of all its rows (its two and its cuts, ``≥ 0``)
    scaled so that they sum to ``c_k``, the ``t̃_g`` column's stationarity (no multiplier at all:
    ``μ± = c_k/2``). Where
    ``c_k < 0`` (heat would lower the cost: possible only through the sign of a terminal term)
    ``μ± = 0`` and the bound pays ``η_k · T̄_k``, ``T̄_k`` an a-priori bound on the heat
    ``Σ_g t̃_g`` of sample ``k`` at every point of cost ``≤ ub_scaled`` (from ``Q1 Δd² ≤ UB``).

    Returns a dict with ``lower`` (scaled), ``deficit`` (the ``η_k > 0`` penalty, scaled) and
    ``n_deficit``.
    """
    N, s = qp.N, D_SCALE
    a4m1 = qp.A4 - 1.0
    v = qp.P @ w + qp.q
    vx = v[qp.ox : qp.od].reshape(N + 1, 5)
    vd = v[qp.od : qp.ou]
    ve = v[qp.oe : qp.ot]
    x0, sd0 = qp.z0[:5], s * qp.z0[5]
    wx = w.copy()
    wx[qp.ou : qp.oe] = 0.0  # the input part of ŵ is chosen below (_input_part)
    quad_term = -0.5 * float(wx @ (qp.P @ wx)) + qp.const
    if not qp.abs_model:
        M = np.zeros((6, 6))
        M[:5, :5] = qp.A1
        M[:5, 5] = qp.A2 / s
        M[5, :5] = s * qp.A3
        M[5, 5] = qp.A4
        W = np.empty((N, 6))
        W[:, :5] = -vx[1:]
        W[:, 5] = -vd[1:]
        W[:-1, :5] -= s * ve[1:, None] * qp.A3[None, :]
        W[:-1, 5] -= a4m1 * ve[1:]
        Z = backward(M, W)  # (λ_k, κ_k), k = 0 … N−1
        lam, kap = Z[:, :5], Z[:, 5]
        eta = kap - ve
        alpha_x = qp.A1.T @ lam[0] + s * qp.A3 * eta[0] - vx[0]
        alpha_d = kap[0] + a4m1 * eta[0] + qp.A2 @ lam[0] / s - vd[0]
        rho = lam @ qp.B1 + s * qp.B2 * eta
        lower = quad_term - float(x0 @ alpha_x + sd0 * alpha_d) + _input_part(qp, w, rho)
        return {"lower": lower, "deficit": 0.0, "n_deficit": 0}
    # "abs": the heat costates first (A2 = 0: they do not see λ)
    Wk = -vd[1:].copy()
    Wk[:-1] -= a4m1 * ve[1:]
    kap = backward(np.array([[qp.A4]]), Wk[:, None])[:, 0]
    eta = kap - ve
    c = -eta
    cp = np.maximum(c, 0.0)
    gk = qp.group_k
    nG = gk.size
    zp = z[qp.n_eq : qp.n_eq + 2 * nG : 2]
    zm = z[qp.n_eq + 1 : qp.n_eq + 2 * nG : 2]
    nu = np.clip(zp - zm, -cp[gk], cp[gk])
    ex = np.zeros((N, 5))
    eu = np.zeros(N)
    if qp.cut_group is not None:
        # groups with cuts: the multipliers of all their rows, scaled to sum to c_k (the t̃_g
        # column's stationarity); no multiplier at all: μ± = c_k/2 (ν = 0) as above
        cg = qp.cut_group
        r0 = qp.n_eq + 2 * nG + 2 * N
        yc = np.maximum(z[r0 : r0 + cg.size], 0.0)
        tot = np.maximum(zp, 0.0) + np.maximum(zm, 0.0)
        tot += np.bincount(cg, weights=yc, minlength=nG)
        fac = np.divide(cp[gk], tot, out=np.zeros(nG), where=tot > 0.0)
        has = np.unique(cg)
        nu[has] = ((np.maximum(zp, 0.0) - np.maximum(zm, 0.0)) * fac)[has]
        yc = yc * fac[cg]
        np.add.at(ex, gk[cg], s * qp.cut_G * yc[:, None])
        eu += np.bincount(gk[cg], weights=s * qp.cut_h * yc, minlength=N)
    np.add.at(ex, gk, s * qp.G * nu[:, None])
    eu += np.bincount(gk, weights=s * qp.h * nu, minlength=N)
    W = -vx[1:].copy()
    W[:-1] -= ex[1:]
    lam = backward(qp.A1, W)
    alpha_x = qp.A1.T @ lam[0] - ex[0] - vx[0]
    alpha_d = kap[0] + a4m1 * eta[0] - vd[0]
    rho = lam @ qp.B1 - eu
    lower = quad_term - float(x0 @ alpha_x + sd0 * alpha_d) + _input_part(qp, w, rho)
    bad = eta > 0.0
    deficit = 0.0
    if np.any(bad):
        if q1 <= 0.0:
            return {"lower": -np.inf, "deficit": np.inf, "n_deficit": int(bad.sum())}
        # a-priori bound on Σ_g t̃_g = δ̃_k − (A4 − 1) d̃_k at any point of cost ≤ ub
        step = s * np.sqrt(max(ub_scaled, 0.0) * qp.scale / q1)
        kk = np.arange(N)
        T_bar = step + abs(a4m1) * (abs(sd0) + kk * step)
        deficit = float(eta[bad] @ T_bar[bad])
        lower -= deficit
    return {"lower": lower, "deficit": deficit, "n_deficit": int(bad.sum())}
