"""The value of the rest of an episode with the heat priced by its ageing, on the ``"abs"`` model:
an iteratively reweighted LQ tracker (IRLS), the terminal cost ``"reweighted"`` of
:class:`controllers.mpc.MPCController`.

With the insulation ageing in the cost (``Q_life > 0``, docs/model.md §2) the heat of the
``"abs"`` model, ``heat_j = Σ_n iw_n |i_n(x_j, u_j)|`` over the quadrature's nodes ``n`` (the
current ``i_n = ix_nᵀx_j + iu_n u_j`` inside sample ``j``, :func:`ema_env.model.abs_quadrature`),
costs the ageing of every later step: ``π_j heat_j`` with the heat price

    π_j = Σ_{m ≥ j} A4^{m−j} f'(d_{m+1}),   f(d) = Q_life dt (e^{c d} − 1)

(heat at ``j`` raises ``d_{m+1}`` by ``A4^{m−j}``). That is an ℓ1 cost on the current, which an
LQ value function cannot carry; a controller whose look-ahead prices future currents at zero (the
plant's LQ value after a short window) puts off every correction. Each ``|i|`` is majorised at the
last plan's current ``î`` by the quadratic ``i²/(2 max(|î|, ε)) + const`` (tight at ``|î| ≥ ε``),
so the stage cost becomes a quadratic form ``wᵀM_j w`` in ``w = [x_j; u_j]``:

    M_j = Σ_n π_j iw_n / (2 max(|î_{j,n}|, ε)) · v_n v_nᵀ  +  Q1 g_j g_jᵀ,   v_n = [ix_n; iu_n]

(``g_j = Σ_n iw_n sign(î_{j,n}) v_n``: the heat linearised at the plan's signs, for the paper's
``Q1 Δd²``), and the time-varying LQ tracker with these weights
(:func:`controllers._kernels.reweighted_pass`) gives the next plan. Repeated, this is iteratively
reweighted least squares for the ℓ1 heat (with ``π`` from the plan's own temperatures): at a fixed
point its value function ``V_j(x) = xᵀP_j x − 2v_jᵀx`` is tangent to the ℓ1 problem's along the
plan. The tracking, input and terminal weights are the env's (``Φ_N``'s position term; its
``d_N`` term is left out: the state here is the plant's ``x``). The input bound is not imposed.

:data:`REWEIGHT_FLOOR` ``ε`` bounds the curvature ``π iw / (2ε)`` where the plan's current is
zero: the majoriser is exact there only for currents below ``ε``, and a value with an unbounded
curvature would forbid a controller any current where the plan has none.

    from controllers.reweighted import ReweightedTail
    tail = ReweightedTail(config)                 # an "abs" config with Q_life > 0
    value = tail.solve(reference[k:], z_k, k)     # value.P[j − k], value.v[j − k]: V_j
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ema_env.config import EnvConfig
from ema_env.insulation import ageing_increment, ageing_rate
from ema_env.model import abs_quadrature

from . import _kernels, _qp
from .problem import augmented_lq

__all__ = ["REWEIGHT_FLOOR", "REWEIGHT_ITERATIONS", "REWEIGHT_TOL", "ReweightedTail", "TailValue"]

#: ``ε`` (A): the current below which the majoriser of ``|i|`` is held at the curvature of ``|i| = ε``.
REWEIGHT_FLOOR = 1e-3
#: Reweightings per :meth:`ReweightedTail.solve` at most.
REWEIGHT_ITERATIONS = 30
#: ... fewer once the plan's cost (the env's, on the tail's model) changes by less than this, relative.
REWEIGHT_TOL = 1e-7


@dataclass(frozen=True)
class TailValue:
    """The value function ``V_j(x) = xᵀP[j − k]x − 2 v[j − k]ᵀx`` (+ a constant) of stages
    ``j = k … N`` (``P`` (n + 1, 5, 5), ``v`` (n + 1, 5), ``n = N − k``), the plan it is the
    value of (``plan`` (n, 6): ``x_j``, ``u_j``), its cost (tracking, input, ``Q1`` and ageing
    at the price ``q_life``, on the abs model's heat), its ageing ``Σ Δa_j`` (s at ambient), the
    price and the reweightings done."""

    k: int
    P: np.ndarray
    v: np.ndarray
    plan: np.ndarray
    cost: float
    ageing: float
    q_life: float
    iterations: int


class ReweightedTail:
    """The reweighted LQ tracker of the module docstring for one task (an :class:`EnvConfig`
    with ``thermal_model="abs"``).

    Args:
        config: the task (its model, weights, ``episode_steps`` and ``terminal_cost``).
        floor: :data:`REWEIGHT_FLOOR` (A, > 0).
        iterations: :data:`REWEIGHT_ITERATIONS` (≥ 0; 0 is the tracker without the heat's price).

    Raises:
        ValueError: a config whose thermal model is not ``"abs"``, or a bad ``floor``/``iterations``.
    """

    def __init__(self, config: EnvConfig, floor: float = REWEIGHT_FLOOR, iterations: int = REWEIGHT_ITERATIONS) -> None:
        model, w = config.model, config.weights
        if model.thermal_model != "abs":
            raise ValueError(f"ReweightedTail needs thermal_model='abs' (the heat |i|), got {model.thermal_model!r}")
        if not (isinstance(floor, (int, float)) and np.isfinite(floor) and floor > 0):
            raise ValueError(f"floor must be a positive finite current (A), got {floor!r}")
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 0:
            raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
        self.config = config
        self.halving = float(w.life_halving)
        self.floor = float(floor)
        self.iterations = int(iterations)
        self.N = int(config.episode_steps)
        self.A = np.ascontiguousarray(model.A[:5, :5], dtype=np.float64)
        self.B = np.ascontiguousarray(model.B[:5, 0], dtype=np.float64)
        self.A4 = float(model.A4[0, 0])
        self.R = float(w.R[0, 0])
        self.Q1 = float(w.Q1[0, 0])
        self.dt = float(model.dt)
        self.q_life = float(w.Q_life)
        self.age_c = ageing_rate(w.life_halving)
        lq = augmented_lq(model, w)
        Qc = lq.Cy.T @ lq.Qy @ lq.Cy
        self.Qx = np.ascontiguousarray(Qc[:5, :5])
        self.track = config.task == "track"
        self.qx_unit = (lq.Cy.T @ lq.Qy)[:5, 0].copy() if self.track else np.zeros(5)
        self.qy = float(lq.Qy[0, 0]) if self.track else 0.0  # the tracking cost's constant per r²
        if config.terminal_cost:
            self.P_N = np.ascontiguousarray(0.5 * (lq.P_N[:5, :5] + lq.P_N[:5, :5].T))
            self.v_N_unit = (lq.Cy.T @ lq.Sy_N)[:5, 0].copy() if self.track else np.zeros(5)
        else:
            self.P_N = np.zeros((5, 5))
            self.v_N_unit = np.zeros(5)
        _, ix, iu, iw = abs_quadrature(model.params, model.dt, model.abs_panels, model.abs_nodes)
        self.V = np.vstack([np.asarray(ix, dtype=np.float64), np.asarray(iu, dtype=np.float64)[None, :]])  # (6, nodes)
        self.iw = np.asarray(iw, dtype=np.float64)
        self.VV = np.einsum("an,bn->nab", self.V, self.V).reshape(self.iw.size, 36)  # v_n v_nᵀ per node

    def solve(self, reference: np.ndarray, z: np.ndarray, k: int = 0, q_life: float | None = None,
              iterations: int | None = None, start: np.ndarray | None = None) -> TailValue:
        """The value of stages ``k … N`` from the state ``z`` (6,) at step ``k``.

        Args:
            reference: ``r_k … r_N`` (N − k + 1,) (``task="track"``; ignored for ``"regulate"``).
            z: ``[x_k; d_k]`` (6,).
            k: the step (``0 ≤ k < N``).
            q_life: the price of the ageing (≥ 0); None: the config's ``Q_life``.
            iterations: reweightings at most; None: the tail's.
            start: None (the first pass without the heat's price), or a plan ``(N − k, 6)``
                (``x_j``, ``u_j``) whose currents and temperatures give the first pass's weights
                (a warm start: the reweighting continues from that plan).
        """
        n = self.N - int(k)
        if not 0 < n <= self.N:
            raise ValueError(f"k must be a step 0 … {self.N - 1}, got {k!r}")
        z = np.asarray(z, dtype=np.float64).reshape(6)
        r = np.asarray(reference, dtype=np.float64).reshape(-1)
        if self.track and r.size < n + 1:
            raise ValueError(f"reference must hold r_k … r_N ({n + 1} samples), got {r.size}")
        qx = np.ascontiguousarray(np.outer(r[:n], self.qx_unit) if self.track else np.zeros((n, 5)))
        v_N = self.v_N_unit * (r[n] if self.track else 0.0)
        x0 = np.ascontiguousarray(z[:5])
        price = self.q_life if q_life is None else float(q_life)
        iters = self.iterations if iterations is None else int(iterations)
        if start is None:
            M = np.zeros((n, 6, 6))
        else:
            plan = np.asarray(start, dtype=np.float64)
            if plan.shape != (n, 6) or not np.all(np.isfinite(plan)):
                raise ValueError(f"start must be a finite plan of shape ({n}, 6) (x_j, u_j), got {np.shape(start)}")
            M = self._weights(np.ascontiguousarray(plan), qx, z, n, r, price)[0]
        Ps, vs, XU = np.empty((n + 1, 5, 5)), np.empty((n + 1, 5)), np.empty((n, 6))
        last = np.inf
        done = 0
        cost = ageing = np.inf
        for it in range(iters + 1):
            _kernels.reweighted_pass(self.A, self.B, self.Qx, qx, self.R, M, self.P_N, v_N, x0, Ps, vs, XU)
            M_next, cost, ageing = self._weights(XU, qx, z, n, r, price)
            if it == iters or abs(cost - last) <= REWEIGHT_TOL * max(abs(cost), 1e-300):
                break
            M, last, done = M_next, cost, it + 1
        return TailValue(k=int(k), P=Ps, v=vs, plan=XU, cost=float(cost), ageing=float(ageing),
                         q_life=price, iterations=done)

    def _weights(self, XU: np.ndarray, qx: np.ndarray, z: np.ndarray, n: int, r: np.ndarray, price: float
                 ) -> tuple[np.ndarray, float, float]:
        """The stage weights ``M_j`` (n, 6, 6) at the plan ``XU`` from ``z`` (the ageing priced
        ``price``, 1/s), the plan's cost and its ageing (its temperatures from the plan's heat, the
        env's quadrature ``Σ_n iw_n |i_n|`` of the node currents, :func:`controllers._qp.heat_temperatures`)."""
        I = XU @ self.V  # node currents (n, nodes)
        absI = np.abs(I)
        d = _qp.heat_temperatures(float(z[5]), self.A4, absI @ self.iw)
        pi = _qp.ageing_price(d[1:], self.A4, price, self.dt, self.age_c)
        W = (pi[:, None] * self.iw[None, :]) / (2.0 * np.maximum(absI, self.floor))
        M = (W @ self.VV).reshape(n, 6, 6)
        if self.Q1 > 0.0:
            g = (np.sign(I) * self.iw[None, :]) @ self.V.T  # (n, 6)
            M += self.Q1 * g[:, :, None] * g[:, None, :]
        X, U = XU[:, :5], XU[:, 5]
        track = float(np.einsum("ja,ab,jb->", X, self.Qx, X) - 2.0 * np.sum(qx * X)) + self.qy * float(r[:n] @ r[:n])
        dd = np.diff(d)
        ageing = float(np.sum(ageing_increment(d[1:], self.dt, self.halving)))
        cost = track + self.R * float(U @ U) + self.Q1 * float(dd @ dd) + price * ageing
        return np.ascontiguousarray(M), cost, ageing
