"""Degradation-aware receding-horizon control (MPC) of ``EMADegradation-v0``.

At each step ``k`` the controller measures ``z_k = [x_k; d_k]``, solves the finite-horizon QP
over the next ``h = min(H, N − k)`` samples (``H`` = ``horizon``; the horizon shrinks at the end
of the episode, where the env's own terminal term is used) and applies the first input:

    min  Σ_{j<h} (C1 x_j − r_{k+j})ᵀQ(C1 x_j − r_{k+j}) + u_jᵀR u_j + Q1 Δd_j²  +  V_f(x_h, d_h)
    s.t. x_0 = x_k, d_0 = d_k,  x_{j+1} = A1 x_j + A2 d_j + B1 u_j,  |u_j| ≤ ū = action_limit,
         "abs":    d_{j+1} = A4 d_j + Σ_p t_{j,p},  t_{j,p} ≥ ±(G_p x_j + h_p u_j)
         "linear": d_{j+1} = A3 x_j + A4 d_j + B2 u_j

(the cost (25) and the models (3)/(43) of :mod:`controllers.optimal`; ``"abs"`` plans with the
relaxation of the env's quadrature by ``panels`` equal node groups per sample, which is exact
where the current keeps its sign within a group). The preview is ``r_k … r_{k+h}``: the
controller reads the episode's reference (as :class:`controllers.LQTPolicy` does) but uses only
these ``h + 1`` samples at step ``k``.

Horizon: ``horizon=None`` (default) is :func:`horizon_for` the config's ``Q1`` (50 up to
``Q1 = 1e8``, doubled per decade above): the thermal costate is slow, so the window must grow
with the weight on heating; with the ``"reweighted"`` terminal it is :data:`REWEIGHTED_HORIZON`
(1).

Terminal cost ``V_f`` (``terminal=``):

- ``"tail"``: the whole episode's exact value function at ``k + h`` with the reference held at
  ``r_{k+h}`` after the preview, ``V(z) = zᵀP_{k+h}z − 2 r_{k+h} w_{k+h}ᵀ z`` (one backward pass
  of the exact LQT per episode, :mod:`controllers.exact`); it carries the thermal costate and is
  the env's ``Φ_N`` at the episode's end. Linear plan and ``solver="riccati"`` only;
- ``"dare"``: ``(x_h − x̄)ᵀ P∞_xx (x_h − x̄)`` with ``P∞`` the stabilising solution of the linear
  model's DARE on the augmented LQ of :mod:`controllers.problem` (verified by
  :func:`controllers.solve_dare`) and ``x̄`` the plant's steady state at ``C1 x̄ = r_{k+h}``
  (zero for ``task="regulate"``); the ``d`` block is not used (the level of ``d`` has no steady
  state, and the linear model's "cooling" price ``P∞_dd`` means nothing for ``|i|``);
- ``"dare_plant"``: the same around ``x̄`` with ``P∞`` of the plant-only LQ that prices the
  heating rate ``Δd ≈ A3 x + B2 u`` (``Qx = C1ᵀQC1 + A3ᵀQ1A3``, cross term ``A3ᵀQ1B2``,
  ``R + B2ᵀQ1B2`` on ``A1, B1``);
- ``"env"``: the env's terminal term ``Φ`` (S̄_N, P̄_N, eq. (25)) at the horizon's end;
- ``"none"``;
- ``"reweighted"`` (abs model and abs plan): the value of the rest of the episode with the heat
  priced by the ageing it causes, ``V_{k+h}(x) = xᵀP x − 2vᵀx`` of
  :class:`controllers.reweighted.ReweightedTail` (an iteratively reweighted LQ tracker over the
  episode's whole remaining reference, solved once per episode from its first state). The
  terminals above price the currents after the window at zero ageing, so where the ageing
  dominates the cost the controller puts off every correction to a future that never pays for it
  (it ages less than the optimum and tracks several times worse; docs/optimum.md). Unlike the
  others this terminal reads the reference beyond the window, as the LQT policies do. With it the
  window is one step by default (:data:`REWEIGHTED_HORIZON`): the tail carries the plan and the
  window the input bound and the step's heat on the node groups; longer windows send more steps
  to OSQP, whose accuracy the tail's large curvatures limit, and cost more;
- ``"auto"`` (default): ``"reweighted"`` for the abs plan of the abs model with ``Q_life > 0``;
  otherwise ``"tail"`` for the linear plan with the Riccati solver; otherwise
  ``"dare"`` for ``task="track"`` with ``Q1 > 0`` and ``"dare_plant"`` for ``"regulate"`` or
  ``Q1 = 0`` (measured on 4 held-out abs episodes at ``Q1 = 0`` with the ageing term,
  ``Q_life`` 10-1e3: ``"dare_plant"`` 1.0001-1.001 × J*, ``"dare"`` up to 1.054 × J*; both
  1.0000 at ``Q_life = 0``, 1.015-1.036 at 1e5).

At the episode's end (``k + h = N``) ``V_f`` is the env's ``Φ_N`` iff ``config.terminal_cost``,
so that with ``H ≥ N`` the controller solves the whole remaining problem at every step.

Insulation ageing (``config.weights.Q_life > 0``, the env's ``Q_life · Δa_k``, ``Δa_k = dt ·
expm1(c d_{k+1})``, ``c = ln 2 / life_halving``): the term is smooth and the temperature moves by
~1e-4 K per step, so each step expands ``f(d) = Q_life dt (e^{cd} − 1)`` to second order around
the temperatures ``d̂_1 … d̂_h`` the previous plan predicted (shifted by one stage; ``d_k`` held at
an episode's start): a weight ``½ f''(d̂_s)`` on ``d_s²`` and a linear term on ``d_s`` at every
state of the horizon, which the Riccati recursion and the OSQP QP take as they take the other
weights. The plan is expanded again around its own temperatures until they move by less than
:data:`AGEING_TOL` ``/ c`` (a Newton iteration on the smooth term: with ``H ≥ N`` the MPC then
solves the whole remaining problem with ageing). The ageing is cumulative: heat added within the
horizon raises ``d`` for the rest of the episode, so ``V_f`` also prices ``d_h`` with the ageing
of the ``M = N − k − h`` steps after the horizon, expanded around ``d̂_h`` held: ``f'(d̂_h)
Σ_{m=1}^{M} A4^m`` per kelvin (and ``½ f''(d̂_h) Σ A4^{2m}`` on ``(d_h − d̂_h)²``), the abs
model's sensitivity of ``d_{h+m}`` to ``d_h`` (its heat does not depend on ``d``). The ``"tail"``
terminal (linear plan) prices the same linear part with the linear model's value function for a
cost ``d_j`` on every later state, computed once per episode beside the exact LQT's (the future
inputs respond to the price there, e.g. the linear model's "cooling" current). With
``Q_life = 0`` none of this is computed: the controller is the one without the term.

Ageing budget (``life_budget=B``, s at ambient; abs model and plan, ``"reweighted"`` terminal):
the controller minimises the cost without the ageing term (the config's ``Q_life`` is not used)
subject to the episode's ageing ``Σ_k Δa_k ≤ B``, as :func:`controllers.solve_optimal`'s budget
form does, by planning with a price ``μ`` on the ageing in its place. At the first step of an
episode and then every ``budget_period`` steps (:data:`BUDGET_PERIOD`) ``μ`` is set so that the
reweighted tail's plan of the rest of the episode from the measured state ages at most the
budget left, ``B`` minus the ageing of the steps so far (counted from the measured temperatures,
``Δa_{k−1} = dt·expm1(c d_k)``): ``μ = 0`` when the plan without a price fits, else bracketed by
factors of 10 and bisected geometrically (:data:`BUDGET_BISECTIONS`, each trial a tail of
:data:`BUDGET_ITERATIONS` reweightings), keeping the price that fits. The budget is thus spent as
the ageing-optimal plan at that price spends it, and re-set from where the episode is. It is met
to the accuracy of the tail's plan (the closed loop follows it closely; ``budget_prices(i)`` lists
each setting). A budget below the ageing of the winding without any current from the episode's
first state (heat is never negative on ``"abs"``) is refused there (``ValueError``, by name); one
that later cannot be met from where the episode is leaves ``μ`` at :data:`BUDGET_PRICE_MAX`.

Solvers (``solver=``):

- ``"riccati"`` (default): each step's QP solved by Riccati recursions over the horizon (compiled,
  :func:`controllers._kernels.mpc_plan`) inside an active-set loop started from the previous plan
  shifted by one stage: each stage's input is free or at a bound ``±action_limit``, and on the
  ``"abs"`` plan each node group's current has a fixed sign or is held at zero (the kink of
  ``|i|``, kept where the subgradient condition holds). The same problem as the QP above wherever
  the heat price is positive. A step whose active set does not settle is solved by OSQP
  (``stats()`` and :meth:`MPCController.step_times` count them), unless its last plan is nearly
  consistent: its first input steady in the last pass and the heat it misstates cheap
  (:data:`UNSETTLED_TOL`, :data:`UNSETTLED_DU`).
- ``"osqp"``: the QP above by OSQP (ADMM with a cached sparse LDLᵀ factorisation of the KKT
  matrix; the matrices are the same at every step, the linear cost term and the initial-state
  bounds updated in place, the previous solution shifted by one stage as the warm start).
  ``max_iter`` caps the work per step (the last iterate is applied if the cap is hit; ``stats()``
  counts it). Temperatures in millikelvin: in kelvin the heat rows are 1e6 below the plant rows
  and OSQP hits its iteration limit.

Step times and ``J / J*`` of both solvers: ``ema-degradation bench mpc`` (docs/optimum.md).

    from controllers.mpc import MPCPolicy
    pol = MPCPolicy(env)                     # horizon_for(Q1), the Riccati solver
    action, _ = pol.predict(obs, episode_start=np.array([True]))
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ema_env.config import env_config
from ema_env.insulation import ageing_increment, ageing_rate
from ema_env.model import abs_quadrature

from . import _kernels, _qp
from ._qp import COO
from .dare import solve_dare
from .env_access import episode_reference
from .observation import ClipCounts, ObservationReader
from .policy import (
    check_episode_start,
    check_observation,
    env_steps,
    resync_starts,
    start_steps,
    step_counter,
)
from .problem import augmented_lq
from .reweighted import ReweightedTail, TailValue

__all__ = ["MPCController", "MPCPolicy", "TERMINALS", "SOLVERS", "DEFAULT_HORIZON", "DEFAULT_PANELS", "REWEIGHTED_HORIZON",
           "horizon_for"]

TERMINALS = ("auto", "dare", "dare_plant", "env", "none", "reweighted", "tail")
SOLVERS = ("riccati", "osqp")
#: Riccati solver, abs plan: a node group's current within SIGN_TOL × (the plan's largest group
#: current) of zero on the other side than planned counts as consistent (its heat is then off by
#: at most 2 × that); without it the active set can cycle between two plans that differ by that.
SIGN_TOL = 1e-4
#: Riccati solver, abs plan: a node group's current ``s`` of the other sign than planned is also
#: consistent when the heat it misstates costs ``2 |π s| ≤ SIGN_COST_TOL × cost_scale`` (``π`` the
#: stage's heat price; ``cost_scale`` the QP's, :class:`MPCController`); without it the active
#: set cycles where the heat has (almost) no price, e.g. ``Q1 = 0`` with little or no ageing.
SIGN_COST_TOL = 1e-7
#: Riccati solver, abs plan: a step whose active set does not settle within :data:`MAX_PASSES` is
#: still solved by its last plan when that plan is within the bounds and misstates the heat by a
#: cost of at most ``UNSETTLED_TOL × cost_scale`` (the cycles are mostly between near-equal plans
#: where the current stays near zero, e.g. holding a position); only the others go to OSQP.
#: Measured on 4 held-out abs episodes at ``Q1 = 1e8`` (with :data:`UNSETTLED_DU`): OSQP steps
#: 298 → 154 of 12,000 (most of the rest in the last H steps), ``J`` changed by at most 6e-7.
UNSETTLED_TOL = 1e-5
#: ... and when its first input moved by at most ``UNSETTLED_DU × action_limit`` in the last pass
#: (the cycle is in later stages: the input applied now is the same either way).
UNSETTLED_DU = 1e-6
#: Riccati solver: passes (one Riccati recursion each, ~20 µs at H = 50) before a step is handed
#: to OSQP. On the held-out abs episodes at Q1 = 1e8 ~97 % of the steps settle within 3 passes.
MAX_PASSES = 12
#: Ageing term (``Q_life > 0``): the plan is expanded again around its own temperatures while they
#: differ from the expansion point by more than ``AGEING_TOL / c`` K (``c = ln 2 / h``; the price
#: ``Q_life dt c e^{c d}`` of the expansion is then right to ``AGEING_TOL² / 2`` relative), at most
#: ``AGEING_EXPANSIONS`` times per step.
AGEING_TOL = 1e-3
AGEING_EXPANSIONS = 4
#: Default horizon (samples): ``ema-degradation bench mpc`` measures cost against H and time (docs/optimum.md).
DEFAULT_HORIZON = 50
#: Default horizon with the ``"reweighted"`` terminal: the tail carries the plan, the window the
#: input bound and the step's own heat (module docstring).
REWEIGHTED_HORIZON = 1
#: ``life_budget``: steps between two settings of the ageing's price ``μ`` (module docstring).
BUDGET_PERIOD = 1000
#: ... the reweightings of each trial plan, the geometric bisections, the first trial price and
#: the range of prices (1/s).
BUDGET_ITERATIONS = 10
BUDGET_BISECTIONS = 6
BUDGET_PRICE_START = 1e4
BUDGET_PRICE_MIN = 1e-2
BUDGET_PRICE_MAX = 1e12


def _dare_kind(cfg: Any) -> str:
    """The ``"auto"`` terminal of the abs plan (module docstring)."""
    return "dare" if cfg.task == "track" and float(cfg.weights.Q1[0, 0]) > 0.0 else "dare_plant"


def horizon_for(q1: float) -> int:
    """The default horizon at degradation weight ``Q1``: :data:`DEFAULT_HORIZON` up to ``Q1 =
    1e8``, doubled per decade above (100 at 1e9, 200 at 1e10; at most 1600). The thermal costate
    is slow: measured on held-out linear episodes, H = 50 / 100 / 200 at Q1 = 1e10 cost 1.27 /
    1.09 / 1.011 × J* with the ``"tail"`` terminal, and Fig. 2 at 1e9 1.035 / 1.0012 at 50 / 100."""
    q1 = float(q1)
    if not np.isfinite(q1) or q1 <= 1e8:
        return DEFAULT_HORIZON
    return int(min(1600, round(DEFAULT_HORIZON * 2.0 ** np.log10(q1 / 1e8))))
DEFAULT_PANELS = 6
_S = _qp.D_SCALE
_MAX_ITER = 7  # OSQP_MAX_ITER_REACHED
_INF = 1e30  # OSQP_INFTY
_TWIST_SCALE = 1e4  # ξ_1 = 1e4 (θ_m − n θ_l): the twist is ~1e-5 rad per ampere of load torque
_TWIST_RATE_SCALE = 10.0  # ξ_2 = 10 (ω_m − n ω_l)

#: OSQP settings (``MPCController(osqp_settings=...)`` overrides them). ``eps = 1e-4``: on the
#: held-out episodes 1e-5 gives the same closed-loop cost (to 1e-5 relative) with 50 % more
#: iterations; the cost is set by the planning model (node groups), not the solver. The QP is always
#: feasible (any |u| ≤ ū gives a trajectory) and bounded below (a sum of squares), so OSQP's
#: infeasibility detection, which fires falsely on this badly scaled chain (A1 has entries
#: ~3e3 from the stiff coupling), is switched off with tiny ``eps_prim_inf``/``eps_dual_inf``.
_DEFAULT_OSQP = dict(
    eps_abs=1e-4, eps_rel=1e-4, eps_prim_inf=1e-15, eps_dual_inf=1e-15, polishing=False,
    check_termination=5, adaptive_rho=True, adaptive_rho_interval=25, verbose=False,
    warm_starting=True, scaling=10,
)


class _Structure:
    """Matrices of the horizon-``h`` QP (stage-major layout) for one terminal kind.

    Variables per stage ``j < h``: ``[x_j (5), d̃_j, u_j, δ̃_j, t̃_{j,1..P}]`` (``nv = 8 + P``),
    then ``[x_h (5), d̃_h]``. Rows: 6 initial-state rows, then per stage ``[plant (5),
    integrator d̃_{j+1} − d̃_j − δ̃_j, heat δ̃_j − (A4 − 1)d̃_j − …, 2P group rows, input bound]``.
    """

    def __init__(self, ctl: MPCController, h: int, terminal: str) -> None:
        P = ctl.panels if ctl.plan_abs else 0
        nv = 8 + P
        nr = 8 + 2 * P
        self.h, self.nv, self.nr, self.P = h, nv, nr, P
        n = h * nv + 6
        m = 6 + h * nr
        self.n, self.m = n, m
        s = _S
        A1, A2, A3, A4, B1, B2 = ctl.A1, ctl.A2, ctl.A3, ctl.A4, ctl.B1, ctl.B2
        w = ctl.weights
        c = ctl.cost_scale
        js = np.arange(h)
        X = lambda j, i: j * nv + i  # noqa: E731
        # ---- objective
        coo = COO()
        if w.task == "track":
            qv = float(w.Q[0, 0])
            coo.add(X(js, 3), X(js, 3), np.full(h, 2 * qv))
        else:
            Qx = ctl.Qx
            for a in range(5):
                for b in range(5):
                    if Qx[a, b] != 0:
                        coo.add(X(js, a), X(js, b), np.full(h, 2 * Qx[a, b]))
        coo.add(js * nv + 6, js * nv + 6, np.full(h, 2 * float(w.R[0, 0])))
        q1 = float(w.Q1[0, 0])
        if q1:
            coo.add(js * nv + 7, js * nv + 7, np.full(h, 2 * q1 / s**2))
        xi = h * nv + np.arange(5)
        di = h * nv + 5
        self.term_lin = np.zeros((0, n))  # q = term_lin.T @ target (rows: target components)
        if terminal in ("dare", "dare_plant", "reweighted"):  # reweighted: values set at every step
            Pxx = ctl.P_terminal["dare_plant" if terminal == "reweighted" else terminal]
            coo.add(np.repeat(xi, 5), np.tile(xi, 5), 2 * Pxx.ravel())
        elif terminal == "env":
            if w.task == "track":
                sv = float(w.S_N[0, 0])
                coo.add(np.array([xi[3]]), np.array([xi[3]]), np.array([2 * sv]))
            else:
                coo.add(np.repeat(xi, 5), np.tile(xi, 5), 2 * ctl.Sx.ravel())
            pn = float(w.P_N[0, 0])
            if pn:
                e_idx = np.concatenate([xi, [di]])
                e_val = np.concatenate([A3, [(A4 - 1.0) / s]])
                coo.add(np.repeat(e_idx, 6), np.tile(e_idx, 6), 2 * pn * np.outer(e_val, e_val).ravel())
        d_idx = (js + 1) * nv + 5  # d̃_1 … d̃_h (d̃_h = di)
        if ctl.ageing_on:  # the ageing expansion's weights, set at every step (:meth:`ageing_update`)
            coo.add(d_idx, d_idx, np.zeros(h))
        Pm = coo.matrix((n, n), 1.0 / c)
        self.P = sp.triu(Pm, format="csc")
        self.d_idx = d_idx
        if ctl.ageing_on:
            self.age_pos = self._positions(np.stack([d_idx, d_idx], axis=1), "the temperature")
            self.age_base = self.P.data[self.age_pos].copy()
        if terminal == "reweighted":  # the upper triangle of the terminal block, row-major
            a, b = np.triu_indices(5)
            self.term_ab = (a, b)
            self.term_pos = self._positions(np.stack([xi[a], xi[b]], axis=1), "the terminal state")
        # linear term: q = q_theta ⊙ r (stage θ targets) + terminal target term
        self.theta_idx = X(js, 3)
        self.theta_coef = -2.0 * float(w.Q[0, 0]) / c if w.task == "track" else 0.0
        self.xi = xi
        if terminal in ("dare", "dare_plant"):
            self.term_kind = "dare"
            self.term_coef = -2.0 * Pxx / c  # q[xi] = term_coef @ x̄
        elif terminal == "env" and w.task == "track":
            self.term_kind = "theta"
            self.term_coef = -2.0 * float(w.S_N[0, 0]) / c
        else:
            self.term_kind = "none"
        # ---- constraints
        coo = COO()
        coo.add(np.arange(6), np.concatenate([X(0, np.arange(5)), [5]]), np.ones(6))
        r0 = 6 + js * nr
        for i in range(5):
            coo.add(r0 + i, X(js + 1, i), np.ones(h))
            for jj in range(5):
                if A1[i, jj] != 0:
                    coo.add(r0 + i, X(js, jj), np.full(h, -A1[i, jj]))
            if A2[i] != 0:
                coo.add(r0 + i, js * nv + 5, np.full(h, -A2[i] / s))
            if B1[i] != 0:
                coo.add(r0 + i, js * nv + 6, np.full(h, -B1[i]))
        ri = r0 + 5
        coo.extend([ri, ri, ri], [(js + 1) * nv + 5, js * nv + 5, js * nv + 7], [np.ones(h), -np.ones(h), -np.ones(h)])
        rh = r0 + 6
        coo.add(rh, js * nv + 7, np.ones(h))
        if A4 != 1.0:
            coo.add(rh, js * nv + 5, np.full(h, -(A4 - 1.0)))
        if P:
            G, hg = ctl.G, ctl.hg
            for p in range(P):
                coo.add(rh, js * nv + 8 + p, -np.ones(h))
                for sign, off in ((-1.0, 7 + 2 * p), (1.0, 8 + 2 * p)):
                    rr = r0 + off
                    coo.add(rr, js * nv + 8 + p, np.ones(h))
                    for jj in range(5):
                        if G[p, jj] != 0:
                            coo.add(rr, X(js, jj), np.full(h, sign * s * G[p, jj]))
                    if hg[p] != 0:
                        coo.add(rr, js * nv + 6, np.full(h, sign * s * hg[p]))
        else:
            for jj in range(5):
                if A3[jj] != 0:
                    coo.add(rh, X(js, jj), np.full(h, -s * A3[jj]))
            if B2 != 0:
                coo.add(rh, js * nv + 6, np.full(h, -s * B2))
        rb = r0 + nr - 1
        coo.add(rb, js * nv + 6, np.ones(h))
        self.A = coo.matrix((m, n))
        l = np.zeros(m)
        u = np.zeros(m)
        grp = (r0[:, None] + 7 + np.arange(2 * P)[None, :]).ravel()
        u[grp] = np.inf
        l[rb] = -ctl.u_max
        u[rb] = ctl.u_max
        self.l, self.u = l, u
        self.u_idx = js * nv + 6

    def _positions(self, entries: np.ndarray, what: str) -> np.ndarray:
        """Indices in ``P.data`` of the (row, column) ``entries`` (upper triangle) of ``P``."""
        pos = np.empty(len(entries), dtype=np.int64)
        for s_, (row, col) in enumerate(entries):
            lo, hi = self.P.indptr[col], self.P.indptr[col + 1]
            hit = np.flatnonzero(self.P.indices[lo:hi] == row)
            if hit.size != 1:
                raise RuntimeError(f"the QP's weight on {what} ({row}, {col}) is not stored")
            pos[s_] = lo + hit[0]
        return pos

    def terminal_update(self, q: np.ndarray, P_x: np.ndarray, v_x: np.ndarray, Ti: np.ndarray, c: float) -> np.ndarray:
        """Terminal ``"reweighted"``: the value ``xᵀP_x x − 2v_xᵀx`` (original coordinates) on
        the terminal state: sets ``q`` there in place and returns the values of ``P`` at
        :attr:`term_pos` (QP coordinates ``ξ = T x``, cost scale ``c``)."""
        Pt = Ti.T @ P_x @ Ti
        q[self.xi] = -2.0 * (Ti.T @ v_x) / c
        a, b = self.term_ab
        return 2.0 * Pt[a, b] / c

    def ageing_update(self, q: np.ndarray, w: np.ndarray, lin: np.ndarray, c: float) -> np.ndarray:
        """Add the ageing expansion ``w_s d_s² + lin_s d_s`` (s = 1 … h, kelvin) to ``q`` in place
        and return the new values of ``P`` at :attr:`age_pos` (``d̃ = D_SCALE d``, cost scale ``c``)."""
        q[self.d_idx] += lin / (_S * c)
        return self.age_base + 2.0 * w / (_S**2 * c)

    def linear_term(self, r: np.ndarray, target: np.ndarray | None) -> np.ndarray:
        """``q`` for stage references ``r`` (h,) and the terminal target (x̄ (5,) or r_h)."""
        q = np.zeros(self.n)
        if self.theta_coef:
            q[self.theta_idx] = self.theta_coef * r
        if self.term_kind == "dare" and target is not None:
            q[self.xi] = self.term_coef @ target
        elif self.term_kind == "theta":
            q[self.xi[3]] = self.term_coef * float(target)
        return q


class _Row:
    """One sub-environment's solvers (cached per horizon length and terminal) and warm start."""

    def __init__(self) -> None:
        self.solvers: dict[tuple[int, str], Any] = {}
        self.reference: np.ndarray | None = None
        self.last: tuple[int, np.ndarray, np.ndarray] | None = None  # (h, x, y)
        # Riccati solver: the previous plan's bound activity (h,) and group signs (h, P)
        self.act: np.ndarray | None = None
        self.sig: np.ndarray | None = None
        self.plan: np.ndarray | None = None  # the last step's planned inputs (h,)
        self.dplan: np.ndarray | None = None  # the last step's planned temperatures d_0 … d_h (K)
        self.tail: TailValue | None = None  # terminal "reweighted": the episode's tail value
        self.age_a = 0.0  # the ageing's price × dt the row plans with (Q_life dt, or the budget's μ dt)
        self.mu: float | None = None  # life_budget: the price set last, at step price_k
        self.price_k: int | None = None
        self.spent = 0.0  # life_budget: Σ Δa of the row's steps so far (s at ambient)
        self.k_last: int | None = None
        self.prices: list[tuple[int, float, float, float]] = []  # life_budget: this episode's settings


class MPCController:
    """Receding-horizon controller on the env's model and cost (module docstring), without an env.

    Args:
        config: an :class:`ema_env.config.EnvConfig` (or an env whose ``.unwrapped.config`` is
            one): model, weights, ``action_limit``, ``terminal_cost``, ``N = episode_steps``.
        horizon: ``H`` ≥ 1 samples; None (default): :func:`horizon_for` the config's ``Q1``
            (:data:`REWEIGHTED_HORIZON` with the ``"reweighted"`` terminal).
        thermal_model: the model the controller plans with: ``"abs"`` (default) or ``"linear"``.
        panels: node groups per sample of the ``"abs"`` plan (1 ≤ panels ≤ 800; default :data:`DEFAULT_PANELS`).
        terminal: ``"auto"`` | ``"dare"`` | ``"dare_plant"`` | ``"env"`` | ``"none"`` |
            ``"reweighted"`` | ``"tail"`` (module docstring).
        shrink: plan to the episode's end (``h = min(H, N − k)``, default) or always ``H`` steps
            (references beyond ``r_N`` held at ``r_N``).
        warm_start: start each solve from the previous solution shifted by one stage.
        max_iter: OSQP iteration cap per step.
        osqp_settings: further OSQP settings (override the defaults, e.g. ``eps_abs``).
        life_budget: None, or the episode's ageing budget ``B`` (s at ambient; module docstring).
        budget_period: steps between two settings of the budget's price (≥ 1).

    Use: ``reset(reference)`` at each episode start, then ``control(k, z)`` at step ``k``.

    Raises:
        ValueError: an invalid argument (named).
    """

    def __init__(
        self,
        config: Any,
        horizon: int | None = None,
        thermal_model: str = "abs",
        panels: int = DEFAULT_PANELS,
        terminal: str = "auto",
        shrink: bool = True,
        warm_start: bool = True,
        max_iter: int = 200,
        osqp_settings: dict[str, Any] | None = None,
        solver: str = "riccati",
        life_budget: float | None = None,
        budget_period: int = BUDGET_PERIOD,
    ) -> None:
        cfg = env_config(config, "config")
        if life_budget is not None:
            if isinstance(life_budget, bool) or not isinstance(life_budget, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(life_budget):
                raise ValueError(f"life_budget must be None or a finite number of seconds at ambient, got {life_budget!r}")
            if thermal_model != "abs" or cfg.model.thermal_model != "abs" or terminal not in ("auto", "reweighted"):
                raise ValueError("life_budget needs the 'abs' thermal model in the env and in the plan and the "
                                 f"'reweighted' terminal (got {cfg.model.thermal_model!r}, {thermal_model!r}, "
                                 f"{terminal!r})")
            if isinstance(budget_period, bool) or not isinstance(budget_period, (int, np.integer)) or budget_period < 1:
                raise ValueError(f"budget_period must be an integer >= 1, got {budget_period!r}")
        if terminal == "auto" and thermal_model == "abs" and cfg.model.thermal_model == "abs" \
                and (float(cfg.weights.Q_life) > 0.0 or life_budget is not None):  # module docstring
            terminal = "reweighted"
        if horizon is None:
            horizon = REWEIGHTED_HORIZON if terminal == "reweighted" else horizon_for(float(cfg.weights.Q1[0, 0]))
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        for name, val, lo in (("horizon", horizon, 1), ("panels", panels, 1), ("max_iter", max_iter, 1)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {val!r}")
        if thermal_model not in ("abs", "linear"):
            raise ValueError(f"thermal_model must be 'abs' or 'linear', got {thermal_model!r}")
        if terminal not in TERMINALS:
            raise ValueError(f"terminal must be one of {TERMINALS}, got {terminal!r}")
        if terminal == "reweighted" and (thermal_model != "abs" or cfg.model.thermal_model != "abs"):
            raise ValueError("terminal='reweighted' needs the 'abs' thermal model, in the env and in the plan "
                             f"(got {cfg.model.thermal_model!r} and {thermal_model!r})")
        if terminal == "tail" and solver == "osqp":
            raise ValueError("terminal='tail' needs solver='riccati' (its terminal weight changes every step)")
        for name, val in (("shrink", shrink), ("warm_start", warm_start)):
            if not isinstance(val, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {val!r}")
        if osqp_settings is not None and not isinstance(osqp_settings, dict):
            raise ValueError(f"osqp_settings must be a dict or None, got {type(osqp_settings).__name__}")
        model = cfg.model
        if thermal_model == "abs" and np.any(model.A2 != 0):
            raise ValueError("thermal_model='abs' needs A2 = 0 (the plant must not see the temperature)")
        self.config = cfg
        self.model = model
        self.weights = cfg.weights
        self.life_budget = None if life_budget is None else float(life_budget)
        self.budget_period = int(budget_period)
        self.N = cfg.episode_steps
        self.horizon = int(horizon)
        self.thermal_model = thermal_model
        self.plan_abs = thermal_model == "abs"
        if terminal == "auto":  # measured: see the module docstring
            if thermal_model == "linear" and solver == "riccati":
                terminal = "tail"
            else:
                terminal = _dare_kind(cfg)
        self.terminal = terminal
        self.shrink = bool(shrink)
        self.warm = bool(warm_start)
        self.u_max = float(cfg.action_limit)
        # QP coordinates ξ = T x: the spring twist θ_m − n θ_l and its rate (n = N_cl N_cm, the
        # unloaded ratio) replace θ_m and ω_m, scaled to the size of the other states. In x the
        # stiff coupling puts entries ~3e3 that nearly cancel into A1; in ξ OSQP needs ~25 % fewer
        # iterations and hits its cap far less often (measured).
        n_ratio = model.params.N_cl * model.params.N_cm
        T = np.eye(5)
        T[1] = [0.0, _TWIST_SCALE, 0.0, -_TWIST_SCALE * n_ratio, 0.0]
        T[2] = [0.0, 0.0, _TWIST_RATE_SCALE, 0.0, -_TWIST_RATE_SCALE * n_ratio]
        Ti = np.linalg.inv(T)
        self.T, self.Ti = T, Ti
        self.A1 = T @ np.array(model.A1) @ Ti
        self.A2 = np.zeros(5) if self.plan_abs else T @ np.array(model.A2[:, 0])
        self.A3 = np.array(model.A3[0]) @ Ti
        self.A4 = float(model.A4[0, 0])
        self.B1 = T @ np.array(model.B1[:, 0])
        self.B2 = float(model.B2[0, 0])
        self.Qx = Ti.T @ cfg.weights.Q @ Ti if cfg.task == "regulate" else None
        self.Sx = Ti.T @ cfg.weights.S_N @ Ti if cfg.task == "regulate" else None
        if self.plan_abs:
            _, ix, iu, iw = abs_quadrature(model.params, model.dt, model.abs_panels, model.abs_nodes)
            if panels > iw.size:
                raise ValueError(f"panels must be <= {iw.size} (the quadrature's node count), got {panels}")
            g = _qp.uniform_grouping(1, iw.size, int(panels))
            _, G, self.hg = _qp.group_coefficients(g, np.asarray(ix), np.asarray(iu), np.asarray(iw))
            self.G = G @ Ti
            self.panels = int(self.G.shape[0])
        else:
            self.panels = 0
        # Terminal ingredients: DARE of the linear model's augmented LQ; plant steady state per unit r.
        lq = augmented_lq(model, cfg.weights)
        P_inf, _ = solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)
        self.P_inf = P_inf
        self.P_xx = 0.5 * (P_inf[:5, :5] + P_inf[:5, :5].T)
        # the plant-only LQ with the heating rate Δd ≈ A3 x + B2 u priced (no d state)
        Cy = model.C1 if cfg.task == "track" else np.eye(5)
        A3m, B2m, Q1m = model.A3, model.B2, cfg.weights.Q1
        Pp, _ = solve_dare(model.A1, model.B1, Cy.T @ cfg.weights.Q @ Cy + A3m.T @ Q1m @ A3m,
                           cfg.weights.R + B2m.T @ Q1m @ B2m, A3m.T @ Q1m @ B2m)
        self.P_terminal = {key: Ti.T @ (0.5 * (M + M.T)) @ Ti for key, M in (("dare", self.P_xx), ("dare_plant", Pp))}
        M = np.zeros((6, 6))
        M[:5, :5] = model.A1 - np.eye(5)
        M[:5, 5] = model.B1[:, 0]
        M[5, model.output_index] = 1.0
        rhs = np.zeros(6)
        rhs[5] = 1.0
        self.x_ss_unit = T @ np.linalg.solve(M, rhs)[:5] if cfg.task == "track" else np.zeros(5)
        # objective scale: a per-stage tracking cost of a 0.1-rad error, times H (conditioning only)
        self.cost_scale = max(1.0, float(np.max(np.abs(cfg.weights.Q))) * 0.01 * self.horizon)
        self.settings = {**_DEFAULT_OSQP, "max_iter": int(max_iter), **(osqp_settings or {})}
        self.solver = solver
        self._ageing_setup()
        self._riccati_setup(lq)
        self._structures: dict[tuple[int, str], _Structure] = {}
        self._rows: list[_Row] = []
        self._times: list[float] = []
        self._cpu: list[float] = []
        self._iters: list[int] = []
        self._capped = 0
        self._fallbacks = 0
        self.terminal_fallback = _dare_kind(cfg)
        self._failed = 0

    # ------------------------------------------------------------------ set-up
    def _structure(self, h: int, kind: str) -> _Structure:
        key = (h, kind)
        if key not in self._structures:
            self._structures[key] = _Structure(self, h, kind)
        return self._structures[key]

    def _solver(self, row: _Row, h: int, kind: str):
        key = (h, kind)
        if key not in row.solvers:
            import osqp

            st = self._structure(h, kind)
            solver = osqp.OSQP()
            solver.setup(st.P, np.zeros(st.n), st.A, st.l.copy(), st.u.copy(), **self.settings)
            row.solvers[key] = solver
        return row.solvers[key]

    def _ageing_setup(self) -> None:
        """Constants of the ageing term ``Q_life · dt · expm1(c d_{k+1})`` (module docstring)."""
        w = self.weights
        self.Q_life = float(w.Q_life) if self.life_budget is None else 0.0  # a budget: priced by its μ
        self.ageing_on = self.Q_life > 0.0 or self.life_budget is not None
        self._age_c = ageing_rate(w.life_halving)
        self._age_a = self.Q_life * float(self.model.dt)
        # Σ_{m=1}^{M} A4^m and Σ A4^{2m} for M = 0 … N: the sensitivity of the temperatures after the
        # horizon to d_h (the abs model's d_{j+1} = A4 d_j + heat_j, heat independent of d)
        p = self.A4 ** np.arange(1, self.N + 1, dtype=np.float64)
        self._age_S1 = np.concatenate([[0.0], np.cumsum(p)])
        self._age_S2 = np.concatenate([[0.0], np.cumsum(p * p)])

    def _ageing_point(self, row: _Row, h: int, z: np.ndarray) -> np.ndarray:
        """Expansion temperatures ``d̂_0 … d̂_h``: the last plan's shifted by one stage (its last
        one held), or ``d_k`` held without a plan."""
        out = np.full(h + 1, float(z[5]))
        dp = row.dplan
        if dp is not None and dp.size > 1:
            m = min(h, dp.size - 1)  # out[s] = dp[s + 1] for s < m
            out[:m] = dp[1 : m + 1]
            out[m:] = dp[-1]
            out[0] = z[5]
        return out

    def _ageing_terms(self, k: int, h: int, dhat: np.ndarray, kind: str, age_a: float
                      ) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray | None]:
        """The ageing's second-order expansion around ``dhat`` (h + 1,): ``w_s d_s² + lin_s d_s`` on
        the states ``s = 0 … h − 1`` (``w_0 = lin_0 = 0``: ``d_0`` is measured) and ``(w_h, lin_h)``
        on ``d_h``, which also prices the ageing of the episode after the horizon, ``Σ_{m=1}^{M}
        f(d_{h+m})`` (``M = N − k − h``, ``f(d) = Q_life dt (e^{cd} − 1)``) expanded around ``d̂_h``
        held: with ``d_{h+m} = A4^m d_h + (heat after the horizon)`` (terminals other than
        ``"tail"``; returns ``None`` last), or, ``kind="tail"``, its linear part ``f'(d̂_h) Σ_m
        d_{h+m}`` as the tail's value function ``−2 aᵀz_h`` of the linear model (the future inputs
        respond to the price; returns ``f'(d̂_h) a``, to be added to the terminal's ``p_f``)."""
        c = self._age_c
        f1 = age_a * c * np.exp(c * dhat)  # f'(d̂) (age_a = Q_life dt, or the budget's price μ dt)
        f2 = c * f1  # f''(d̂)
        w = 0.5 * f2
        lin = f1 - f2 * dhat
        w[0] = lin[0] = 0.0
        n_in = self.N - k  # states 1 … N − k are in the episode (shrink=False plans beyond it)
        if h > n_in:
            w[n_in + 1 :] = lin[n_in + 1 :] = 0.0
        M = max(0, self.N - k - h)
        S1, S2 = self._age_S1[M], self._age_S2[M]
        wh = float(w[h] + 0.5 * f2[h] * S2)
        lh = float(lin[h] - f2[h] * S2 * dhat[h])
        if kind == "tail":
            self._tail_values()
            return w[:h], lin[:h], wh, lh, f1[h] * self._tail_age[k + h]
        return w[:h], lin[:h], wh, float(lh + f1[h] * S1), None

    def _riccati_setup(self, lq: Any) -> None:
        """Matrices of the Riccati solver (original coordinates ``z = [x; d]``, kelvin)."""
        model, w = self.model, self.weights
        self._A0 = np.ascontiguousarray(model.A, dtype=np.float64)
        self._B0 = np.ascontiguousarray(model.B[:, 0], dtype=np.float64)
        Cz = lq.Cy
        self._Qc = np.ascontiguousarray(Cz.T @ lq.Qy @ Cz)
        self._qc_unit = (Cz.T @ lq.Qy)[:, 0].copy() if self.config.task == "track" else np.zeros(6)
        self._R = float(w.R[0, 0])
        self._Q1 = float(w.Q1[0, 0])
        self._e_lin = np.ascontiguousarray(model.E[0], dtype=np.float64)
        self._b_lin = float(model.B2[0, 0])
        self._a4m1 = float(model.A4[0, 0]) - 1.0
        if self.plan_abs:
            self._Gg = np.ascontiguousarray(self.G @ self.T)  # back to x coordinates
            self._hg = np.ascontiguousarray(self.hg, dtype=np.float64)
        else:
            self._Gg = np.zeros((1, 5))
            self._hg = np.zeros(1)
        x_ss = self.Ti @ self.x_ss_unit  # plant steady state per unit reference, x coordinates
        self._x_ss = x_ss
        self._term: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # kind -> (Pf, pf per unit target)
        for kind in ("dare", "dare_plant"):
            Pf = np.zeros((6, 6))
            Pxx = self.T.T @ self.P_terminal[kind] @ self.T
            Pf[:5, :5] = Pxx
            pf = np.zeros(6)
            pf[:5] = Pxx @ x_ss
            self._term[kind] = (Pf, pf)
        Sv = (Cz.T @ lq.Sy_N)[:, 0].copy() if self.config.task == "track" else np.zeros(6)
        self._term["env"] = (np.ascontiguousarray(lq.P_N), Sv)
        self._term["none"] = (np.zeros((6, 6)), np.zeros(6))
        self._work: dict[int, tuple[np.ndarray, ...]] = {}
        self._tail: tuple[np.ndarray, np.ndarray] | None = None
        self._reweighted: ReweightedTail | None = None
        self._tail_age: np.ndarray | None = None

    def _tail_values(self) -> tuple[np.ndarray, np.ndarray]:
        """``P_j`` (N+1, 6, 6) and ``w_j`` (N+1, 6) of the whole episode's exact value function
        on the linear model, ``V_j(z) = zᵀP_j z − 2 r w_jᵀz + const`` for a reference held at
        ``r`` from ``j`` to ``N`` (the env's terminal term ``Φ_N`` at ``N``). Computed once."""
        if self._tail is None:
            N = self.N
            Ps, vs = np.empty((N + 1, 6, 6)), np.empty((N + 1, 6))
            qc = np.repeat(self._qc_unit[None, :], N, axis=0)
            E = np.repeat(self._e_lin[None, :], N, axis=0)
            b = np.full(N, self._b_lin)
            Pf, pf = self._term["env"] if self.config.terminal_cost else self._term["none"]
            work = (np.zeros(N, dtype=np.int64), np.zeros((N, 6)), Ps, vs, np.empty((N, 6)), np.empty(N),
                    np.empty(N), np.empty((N + 1, 6)), np.empty(N), np.empty(N), np.zeros(N))
            _kernels._mpc_pass(self._A0, self._B0, self._Qc, qc, self._R, self._Q1, E, b, Pf, pf, np.zeros(6),
                               self.u_max, *work)
            self._tail = (Ps, vs)
            if self.Q_life > 0.0:  # the same value function for the cost d_j on every state j = 1 … N
                va = np.empty((N + 1, 6))
                qa = np.zeros((N, 6))
                qa[:, 5] = -0.5
                _kernels._mpc_pass(self._A0, self._B0, self._Qc, qa, self._R, self._Q1, E, b, Pf, qa[0],
                                   np.zeros(6), self.u_max, *work[:3], va, *work[4:])
                va[:N] -= qa  # without the state's own term: the cost of the states after it
                self._tail_age = va
        return self._tail

    def _workspace(self, h: int) -> tuple[np.ndarray, ...]:
        if h not in self._work:
            self._work[h] = (np.empty((h + 1, 6, 6)), np.empty((h + 1, 6)), np.empty((h, 6)), np.empty(h),
                             np.empty(h), np.empty((h + 1, 6)), np.empty(h), np.empty((h, 6)), np.empty(h),
                             np.empty((h, 6)), np.zeros((h, 6)), np.empty(h), np.zeros(h))
        return self._work[h]

    def _control_row_riccati(self, row: _Row, k: int, h: int, kind: str, rr: np.ndarray, z: np.ndarray
                             ) -> tuple[float, int, bool]:
        """The horizon QP by :func:`controllers._kernels.mpc_plan`: ``(u_0, passes, converged)``."""
        z = np.array(z, dtype=np.float64)  # (writable: the kernels' one array type, as _tail_values passes it)
        Ps, vs, Ks, fs, U, Z, g, E, b, qc, Kh, pi, wd = self._workspace(h)
        np.multiply(rr[:h, None], self._qc_unit[None, :], out=qc)
        if kind == "tail":
            Pt, vt = self._tail_values()
            Pf, pf = Pt[k + h], vt[k + h] * rr[h]
        elif kind == "reweighted":
            Pf, pf = np.zeros((6, 6)), np.zeros(6)
            Pf[:5, :5], pf[:5] = self._reweighted_value(row, k, h, z)
        else:
            Pf, pf_unit = self._term[kind]
            pf = pf_unit * rr[h]
        P = self._Gg.shape[0]
        act, sig = row.act, row.sig
        if self.warm and act is not None:
            hp = act.size
            a = np.zeros(h, dtype=np.int64)
            sg = np.ones((h, P))
            m = min(h, hp - 1)
            a[:m] = act[1 : m + 1]
            sg[:m] = sig[1 : m + 1]
            if m < h:
                a[m:] = act[-1]
                sg[m:] = sig[-1]
        else:
            a = np.zeros(h, dtype=np.int64)
            sg = np.ones((h, P))
        args = (self._A0, self._B0, self._Qc)
        rest = (self._R, self._Q1, self.plan_abs, self._e_lin, self._b_lin, self._Gg, self._hg, self._a4m1)
        work = (SIGN_TOL, Ps, vs, Ks, fs, U, Z, g, E, b, Kh, pi, wd)
        if self.ageing_on:
            it, conv, du0 = self._plan_with_ageing(row, k, h, kind, z, args, qc, rest, Pf, pf, a, sg, work)
        else:
            it, conv, du0 = _kernels.mpc_plan(*args, qc, *rest, Pf, pf, z, self.u_max, a, sg, MAX_PASSES, *work,
                                              SIGN_COST_TOL * self.cost_scale)
        row.act, row.sig = a, sg
        row.plan = U.copy()
        row.dplan = Z[:, 5].copy()
        if not conv and self.plan_abs and du0 <= UNSETTLED_DU * self.u_max:
            conv = self._nearly_settled(U, Z, sg, pi, a, g)
        return float(min(max(U[0], -self.u_max), self.u_max)), int(it), bool(conv)

    def _reweighted_value(self, row: _Row, k: int, h: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Terminal ``"reweighted"``: ``(P, v)`` of the tail's value at step ``k + h`` (5 × 5, 5;
        original coordinates), the tail solved once per episode from the first state it is asked at."""
        if row.tail is None:
            row.tail = self._tail_model().solve(row.reference[k:], z, k, q_life=row.mu)  # (None: the config's)
        j = min(k + h, self.N) - row.tail.k
        return row.tail.P[j], row.tail.v[j]

    def _tail_model(self) -> ReweightedTail:
        if self._reweighted is None:
            self._reweighted = ReweightedTail(self.config)
        return self._reweighted

    def _budget_step(self, row: _Row, k: int, z: np.ndarray) -> None:
        """``life_budget``: count the ageing of the row's last step (``Δa_{k−1} = dt·expm1(c d_k)``,
        from the measured temperature) and, every :attr:`budget_period` steps, set the price."""
        if row.k_last is not None and k == row.k_last + 1:
            row.spent += ageing_increment(float(z[5]), float(self.model.dt), self.weights.life_halving)
        row.k_last = k
        if row.price_k is None or k - row.price_k >= self.budget_period:
            self._set_price(row, k, z)

    def _set_price(self, row: _Row, k: int, z: np.ndarray) -> None:
        """The price ``μ`` whose reweighted plan of steps ``k … N`` from ``z`` ages the remaining
        budget ``B − spent`` (module docstring): 0 when the plan without the price fits, else
        bracketed by factors of 10 from the last price and bisected geometrically
        (:data:`BUDGET_BISECTIONS`), keeping the side that fits; at most :data:`BUDGET_PRICE_MAX`."""
        tail, r = self._tail_model(), row.reference[k:]
        rem = self.life_budget - row.spent
        if row.price_k is None:  # the episode's first setting: a budget no input can meet is refused
            # abs heat is never negative: without current d_{k+j} = A4^j d_k, the least ageing left
            least = float(np.sum(ageing_increment(_qp.passive_temperatures(z[5], self.A4, self.N - k),
                                                  float(self.model.dt), self.weights.life_halving)))
            if rem < least:
                raise ValueError(
                    f"life_budget={self.life_budget:g} s is infeasible from this state: heat is never negative on "
                    f"the 'abs' model, so the winding ages at least {least:.6g} s at ambient over the rest of the "
                    "episode (its ageing without current)")

        def fits(mu: float) -> bool:
            return tail.solve(r, z, k, q_life=mu, iterations=BUDGET_ITERATIONS).ageing <= rem

        if fits(0.0):
            mu = 0.0
        else:
            hi = row.mu if row.mu else BUDGET_PRICE_START
            lo = hi
            if fits(hi):
                while lo > BUDGET_PRICE_MIN and fits(lo / 10.0):
                    lo /= 10.0
                hi, lo = lo, lo / 10.0
            else:
                while hi < BUDGET_PRICE_MAX and not fits(hi * 10.0):
                    hi *= 10.0
                hi, lo = min(hi * 10.0, BUDGET_PRICE_MAX), hi
            for _ in range(BUDGET_BISECTIONS):
                mid = math.sqrt(lo * hi)
                if fits(mid):
                    hi = mid
                else:
                    lo = mid
            mu = hi
        row.mu, row.price_k, row.age_a = mu, k, mu * float(self.model.dt)
        row.tail = tail.solve(r, z, k, q_life=mu)
        row.prices.append((k, mu, rem, row.tail.ageing))

    def budget_prices(self, i: int = 0) -> list[tuple[int, float, float, float]]:
        """``life_budget``: each price set in row ``i``'s current episode, ``(k, μ, remaining budget,
        the plan's ageing at μ)``.

        Raises:
            ValueError: ``i`` is not a row of the controller.
        """
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < len(self._rows):
            raise ValueError(f"i must be a row index 0 … {len(self._rows) - 1}, got {i!r}")
        return list(self._rows[i].prices)

    def _nearly_settled(self, U: np.ndarray, Z: np.ndarray, sig: np.ndarray, pi: np.ndarray, act: np.ndarray,
                        g: np.ndarray) -> bool:
        """An unsettled abs plan whose first input did not move in its last pass (by more than
        :data:`UNSETTLED_DU` × ``action_limit``) is applied when its inputs are within the bounds,
        its first input is not held at a bound that its multiplier would release (``act_0 g_0 > 0``:
        the input applied now is then not the QP's, e.g. a one-step window whose bound the active
        set released its limit of times) and the heat it misstates, ``Σ 2|π_j s_{j,p}|`` over the
        node groups whose current ``s`` has the other sign than planned, costs at most
        :data:`UNSETTLED_TOL` × the QP's cost scale."""
        if np.any(np.abs(U) > self.u_max * (1.0 + 1e-9)):
            return False
        if act[0] in (-1, 1) and act[0] * g[0] > 0.0:
            return False
        h = U.size
        s = Z[:h, :5] @ self._Gg.T + U[:, None] * self._hg[None, :]
        wrong = (sig != 0.0) & (s * sig < 0.0)
        return float(np.sum(np.abs(pi[:, None] * s)[wrong])) * 2.0 <= UNSETTLED_TOL * self.cost_scale

    def _plan_with_ageing(self, row: _Row, k: int, h: int, kind: str, z: np.ndarray, args: tuple, qc: np.ndarray,
                          rest: tuple,
                          Pf: np.ndarray, pf: np.ndarray, a: np.ndarray, sg: np.ndarray, work: tuple
                          ) -> tuple[int, bool, float]:
        """:func:`controllers._kernels.mpc_plan` with the ageing expanded around the last plan's
        temperatures (:meth:`_ageing_terms`), expanded again around the new plan's while the plan's
        temperatures move by more than :data:`AGEING_TOL` ``/ c`` from the expansion point (a
        Newton step on the smooth term; at most :data:`AGEING_EXPANSIONS` expansions)."""
        dhat = self._ageing_point(row, h, z)
        wd, Z = work[-1], work[6]
        Pfa, pfa, qa = Pf.copy(), pf.copy(), np.empty_like(qc)
        passes, conv, du0 = 0, False, np.inf
        for _ in range(AGEING_EXPANSIONS):
            w, lin, wh, lh, pv = self._ageing_terms(k, h, dhat, kind, row.age_a)
            wd[:] = w
            qa[:] = qc
            qa[:, 5] -= 0.5 * lin
            Pfa[5, 5] = Pf[5, 5] + wh
            pfa[:] = pf if pv is None else pf + pv
            pfa[5] -= 0.5 * lh
            it, conv, du0 = _kernels.mpc_plan(*args, qa, *rest, Pfa, pfa, z, self.u_max, a, sg, MAX_PASSES, *work,
                                              SIGN_COST_TOL * self.cost_scale)
            passes += it
            moved = self._age_c * float(np.max(np.abs(Z[1:, 5] - dhat[1:])))
            dhat = Z[:, 5].copy()
            if not conv or moved <= AGEING_TOL:
                break
        return passes, conv, du0

    def _adopt_plan(self, row: _Row, st: _Structure, x: np.ndarray) -> None:
        """Bound activity and group signs of an OSQP plan, as the Riccati solver's next first guess."""
        stages = x[: st.h * st.nv].reshape(st.h, st.nv)
        u = stages[:, 6]
        act = np.zeros(st.h, dtype=np.int64)
        act[u >= self.u_max * (1 - 1e-6)] = 1
        act[u <= -self.u_max * (1 - 1e-6)] = -1
        if self.plan_abs:
            s = stages[:, :5] @ self.G.T + u[:, None] * self.hg[None, :]
            sig = np.where(s < 0, -1.0, 1.0)
        else:
            sig = np.ones((st.h, 1))
        row.act, row.sig = act, sig

    def reset(self, reference: Any = None, z0: Any = None) -> None:
        """Start episode(s): ``reference`` ``r_0 … r_N`` (≥ N + 1 samples, shape (L,) for one
        row or (n_rows, L)). ``task="regulate"``: the reference is zero; pass None (one row) or
        any array with one row per sub-environment. ``z0`` (6,) or (n_rows, 6), optional: solves
        step 0 once to prime the warm start.

        Raises:
            ValueError: a reference of the wrong shape, too short or not finite.
        """
        if self.config.task == "regulate":
            n = 1 if reference is None else np.atleast_2d(np.asarray(reference, dtype=np.float64)).shape[0]
            refs = np.zeros((n, self.N + 1))
        else:
            if reference is None:
                raise ValueError(f"reference is required for task='track': r_0 … r_N, N + 1 = {self.N + 1} samples")
            refs = np.asarray(reference, dtype=np.float64)
            if refs.ndim == 1:
                refs = refs[None, :]
            elif refs.ndim == 3 and refs.shape[2] == 1:
                refs = refs[:, :, 0]
            if refs.ndim != 2:
                raise ValueError(f"reference must have shape (L,) or (n_rows, L), got {np.shape(reference)}")
            if refs.shape[1] < self.N + 1:
                raise ValueError(
                    f"reference is too short: {refs.shape[1]} samples, episode_steps + 1 = {self.N + 1} needed"
                )
            if not np.all(np.isfinite(refs[:, : self.N + 1])):
                raise ValueError("reference must be finite (no NaN or inf)")
        if len(self._rows) != refs.shape[0]:
            self._rows = [_Row() for _ in range(refs.shape[0])]
        for i in range(refs.shape[0]):
            self.reset_row(i, refs[i])
            self.prepare(i)
        if z0 is not None:
            Z0 = np.atleast_2d(np.asarray(z0, dtype=np.float64))
            if Z0.shape != (refs.shape[0], 6):
                raise ValueError(f"z0 must have shape (6,) or ({refs.shape[0]}, 6), got {np.shape(z0)}")
            for i in range(refs.shape[0]):
                self._control_row(i, 0, Z0[i], record=False)

    def prepare(self, i: int = 0) -> None:
        """Set up (once; they are cached) every QP row ``i`` will meet in an episode: horizon
        ``H`` with the chosen terminal and, with ``shrink``, the ``H − 1`` shorter ones of the
        episode's end, so that no step pays for a set-up."""
        while len(self._rows) <= i:
            self._rows.append(_Row())
        row = self._rows[i]
        if self.solver == "riccati":  # the OSQP fallback of the full horizon (abs plan), set up now
            if self.terminal == "tail":
                self._tail_values()
            if self.plan_abs and self.horizon < self.N:
                self._solver(row, self.horizon, self.terminal if self.terminal != "tail" else self.terminal_fallback)
            return
        h_max = min(self.horizon, self.N)
        if self.horizon < self.N or not self.shrink:
            self._solver(row, self.horizon, self.terminal)
        if self.shrink:
            end = "env" if self.config.terminal_cost else "none"
            for h in range(1, h_max + 1):
                self._solver(row, h, end)

    def reset_row(self, i: int, reference: np.ndarray) -> None:
        """Start a new episode on row ``i`` only (``reference`` as in :meth:`reset`, one row)."""
        while len(self._rows) <= i:
            self._rows.append(_Row())
        r = np.asarray(reference, dtype=np.float64).reshape(-1)
        if r.size < self.N + 1:
            raise ValueError(f"reference is too short: {r.size} samples, episode_steps + 1 = {self.N + 1} needed")
        row = self._rows[i]
        row.reference = np.zeros(self.N + 1) if self.config.task == "regulate" else r[: self.N + 1].copy()
        row.last = None
        row.act = row.sig = row.plan = row.dplan = None
        row.tail = None
        row.age_a = self._age_a
        row.mu = row.price_k = row.k_last = None
        row.spent = 0.0
        row.prices = []

    # ------------------------------------------------------------------ control
    def control(self, k: int, z: np.ndarray) -> np.ndarray | float:
        """Input ``u_k`` (rad, ``|u| ≤ action_limit``) for state(s) ``z`` (6,) → float, or
        (n_rows, 6) → (n_rows,), at step ``k`` of the episode(s) started by :meth:`reset`.

        Raises:
            RuntimeError: before :meth:`reset`, or ``k`` outside ``0 … N − 1``.
            ValueError: ``z`` of the wrong shape or not finite.
        """
        if not self._rows or self._rows[0].reference is None:
            raise RuntimeError("MPCController: call reset(reference) before control()")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < self.N:
            raise RuntimeError(f"k must be a step 0 … {self.N - 1} of the episode, got {k!r}")
        Z = np.asarray(z, dtype=np.float64)
        single = Z.ndim == 1
        Z2 = Z.reshape(-1, 6) if Z.size % 6 == 0 and Z.ndim in (1, 2) else None
        if Z2 is None or (single and Z.shape != (6,)) or Z2.shape[0] != len(self._rows):
            raise ValueError(f"z must have shape (6,) or ({len(self._rows)}, 6) (one row per reset reference), got {Z.shape}")
        if not np.all(np.isfinite(Z2)):
            raise ValueError("z must be finite")
        out = np.array([self._control_row(i, int(k), Z2[i]) for i in range(Z2.shape[0])])
        return float(out[0]) if single else out

    def drop_rows(self) -> None:
        """Forget every row's episode (and its warm starts): rows start again with :meth:`reset_row`."""
        self._rows = []

    def control_row(self, i: int, k: int, z: np.ndarray) -> float:
        """Input ``u_k`` (rad) of row ``i`` at its own step ``k`` (rows may be at different steps,
        e.g. sub-environments that reset at different times; see :meth:`reset_row`)."""
        if i >= len(self._rows) or self._rows[i].reference is None:
            raise RuntimeError(f"MPCController: row {i} has no episode; call reset_row({i}, reference) first")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < self.N:
            raise RuntimeError(f"k must be a step 0 … {self.N - 1} of the episode, got {k!r}")
        return self._control_row(int(i), int(k), np.asarray(z, dtype=np.float64).reshape(6))

    def _control_row(self, i: int, k: int, z: np.ndarray, record: bool = True) -> float:
        t0 = time.perf_counter()
        c0 = time.thread_time()
        row = self._rows[i]
        if self.life_budget is not None:
            self._budget_step(row, k, z)
        r = row.reference
        N = self.N
        if self.shrink:
            h = min(self.horizon, N - k)
            kind = ("env" if self.config.terminal_cost else "none") if k + h == N else self.terminal
        else:
            h = self.horizon
            kind = self.terminal
        idx = np.minimum(np.arange(k, k + h + 1), N)
        rr = r[idx]
        if self.solver == "riccati":
            uk, it, conv = self._control_row_riccati(row, k, h, kind, rr, z)
            if conv:
                if record:
                    self._times.append(time.perf_counter() - t0)
                    self._cpu.append(time.thread_time() - c0)
                    self._iters.append(it)
                row.last = None
                return uk
            # the active set did not settle: this step is solved by OSQP (the same plan model)
            self._fallbacks += record
            if kind == "tail":
                kind = self.terminal_fallback
        st = self._structure(h, kind)
        solver = self._solver(row, h, kind)
        if kind in ("dare", "dare_plant"):
            target = self.x_ss_unit * rr[h]
        elif kind == "env":
            target = rr[h]
        else:
            target = None
        q = st.linear_term(rr[:h], target)
        Px, Px_idx = [], []
        if kind == "reweighted":
            Px.append(st.terminal_update(q, *self._reweighted_value(row, k, h, z), self.Ti, self.cost_scale))
            Px_idx.append(st.term_pos)
        l = st.l
        u = st.u
        xi = self.T @ z[:5]
        l[:5] = xi
        u[:5] = xi
        l[5] = u[5] = _S * z[5]
        if self.ageing_on:  # the ageing expanded around the last plan's temperatures
            w, lin, wh, lh, _ = self._ageing_terms(k, h, self._ageing_point(row, h, z), kind, row.age_a)
            Px.append(st.ageing_update(q, np.r_[w[1:], wh], np.r_[lin[1:], lh], self.cost_scale))
            Px_idx.append(st.age_pos)
        if Px:
            solver.update(Px=np.concatenate(Px), Px_idx=np.concatenate(Px_idx))
        solver.update(q=q, l=l, u=u)
        if self.warm and row.last is not None:
            x_ws, y_ws = self._shift(row.last, st)
            solver.warm_start(x=x_ws, y=y_ws)
        elif not self.warm:
            solver.warm_start(x=np.zeros(st.n), y=np.zeros(st.m))
        res = solver.solve(raise_error=False)
        info, x, y = res.info, res.x, res.y
        status = info.status_val
        ok = x is not None and np.all(np.isfinite(x))
        if ok:
            uk = float(np.clip(x[st.u_idx[0]], -self.u_max, self.u_max))
            row.last = (h, np.array(x), np.array(y))
            row.plan = np.array(x[st.u_idx])
            row.dplan = np.r_[z[5], x[st.d_idx] / _S]
            if self.solver == "riccati":  # the next Riccati step starts from this plan
                self._adopt_plan(row, st, x)
        else:  # fall back to the previous plan's next input (or zero)
            uk = 0.0
            if row.last is not None and row.last[0] > 1:
                uk = float(np.clip(row.last[1][st.nv + 6], -self.u_max, self.u_max))
            row.last = None
            row.dplan = None
        if record:
            self._times.append(time.perf_counter() - t0)
            self._cpu.append(time.thread_time() - c0)
            self._iters.append(int(info.iter))
            if status == _MAX_ITER or info.iter >= self.settings["max_iter"]:
                self._capped += 1
            if not ok:
                self._failed += 1
        return uk

    def _shift(self, last: tuple[int, np.ndarray, np.ndarray], st: _Structure) -> tuple[np.ndarray, np.ndarray]:
        """The previous solution advanced by one stage (last stage repeated if the horizon did
        not shrink)."""
        hp, xp, yp = last
        nv, nr, h = st.nv, st.nr, st.h
        xs = np.empty(st.n)
        ys = np.empty(st.m)
        # primal: stages 1 … hp−1 of the previous plan, then its final state
        stages = xp[: hp * nv].reshape(hp, nv)
        fin = xp[hp * nv :]
        if h <= hp - 1:
            xs[: h * nv] = stages[1 : h + 1].ravel()
            nxt = stages[h + 1, :6] if h + 1 < hp else fin
            xs[h * nv :] = nxt
        else:  # h == hp: repeat the last stage
            xs[: (hp - 1) * nv] = stages[1:].ravel()
            xs[(hp - 1) * nv : hp * nv] = stages[-1]
            xs[(hp - 1) * nv : (hp - 1) * nv + 6] = fin
            xs[hp * nv :] = fin
        ycon = yp[6:].reshape(hp, nr)
        ys[:6] = yp[:6]
        if h <= hp - 1:
            ys[6:] = ycon[1 : h + 1].ravel()
        else:
            ys[6 : 6 + (hp - 1) * nr] = ycon[1:].ravel()
            ys[6 + (hp - 1) * nr :] = ycon[-1]
        return xs, ys

    def last_plan(self, i: int = 0) -> np.ndarray:
        """The inputs ``u_0 … u_{h−1}`` (rad) planned at row ``i``'s last step (a copy).

        Raises:
            RuntimeError: row ``i`` has not been stepped.
        """
        if i >= len(self._rows) or self._rows[i].plan is None:
            raise RuntimeError(f"MPCController: row {i} has no plan yet; call control() first")
        return self._rows[i].plan.copy()

    # ------------------------------------------------------------------ statistics
    def step_times(self) -> dict[str, np.ndarray]:
        """Per-step records of :meth:`control` since the controller was made: ``wall`` and
        ``cpu`` (thread CPU) times in s and ``iterations`` (Riccati passes, or OSQP iterations on
        the steps OSQP solved), for pooling over episodes; ``osqp_fallback_steps`` (a count)."""
        return {"wall": np.array(self._times), "cpu": np.array(self._cpu), "iterations": np.array(self._iters),
                "osqp_fallback_steps": np.array(self._fallbacks)}

    def stats(self) -> dict[str, float]:
        """Per-step wall times of :meth:`control` (s: median, p99, max), the same in CPU time of
        the calling thread (``cpu_*``: what the step costs when the machine is not shared), OSQP
        iterations (median, max), steps that hit ``max_iter`` and steps whose solve failed."""
        t = np.array(self._times)
        c = np.array(self._cpu)
        it = np.array(self._iters)
        if t.size == 0:
            return {"steps": 0}
        return {
            "steps": int(t.size),
            "median_s": float(np.median(t)),
            "p99_s": float(np.percentile(t, 99)),
            "max_s": float(t.max()),
            "mean_s": float(t.mean()),
            "cpu_median_s": float(np.median(c)),
            "cpu_p99_s": float(np.percentile(c, 99)),
            "cpu_max_s": float(c.max()),
            "iterations_median": float(np.median(it)),
            "iterations_max": int(it.max()),
            "capped_steps": int(self._capped),
            "failed_steps": int(self._failed),
            "osqp_fallback_steps": int(self._fallbacks),
        }

    def __repr__(self) -> str:
        return (f"MPCController(horizon={self.horizon}, thermal_model={self.thermal_model!r}, "
                f"panels={self.panels}, terminal={self.terminal!r})")


class MPCPolicy(ClipCounts):
    """:class:`MPCController` as a Stable-Baselines3-style policy on ``EMADegradation-v0``.

    ``predict(observation, state=None, episode_start=None, deterministic=True) -> (action,
    state)`` like :class:`controllers.LQTPolicy`: at an episode start (and at the first call) the
    sub-environment's reference is read from the env; each call then acts on ``z_k = obs[:6]``
    with one QP per row and returns the normalised action ``u / action_limit`` clipped to
    ``[-1, 1]`` (float32). Keyword arguments go to :class:`MPCController`.

    On an env that shows noisy outputs (``observation="output"``) pass ``estimator="kalman"``: the
    MPC then plans from the Kalman estimate ``ẑ_{k|k}`` of
    :func:`controllers.estimation.kalman_filter_for` (``kalman``: ``"time_varying"`` or
    ``"steady"``; ``kalman_structure``), certainty equivalence as in :class:`controllers.LQTPolicy`.

    Raises:
        ValueError: an ``env`` that is not ``EMADegradation-v0``, a bad controller argument, an
            output env without ``estimator="kalman"`` (or a state env with it), or sensors for
            which the filter cannot exist (:class:`controllers.estimation.NotDetectableError`).
    """

    def __init__(self, env: Any, estimator: str | None = None, kalman: str = "time_varying",
                 kalman_structure: str = "auto", **kwargs: Any) -> None:
        cfg = env_config(env)
        self.reader = ObservationReader(cfg, env, estimator, kalman, kalman_structure)
        self.estimator = estimator
        self._env = env
        self._steps = step_counter(env)  # the env's step counter: resets it was not told of
        self.config = cfg
        self.controller = MPCController(cfg, **kwargs)
        self.action_limit = cfg.action_limit
        self.observation_space = cfg.observation_space()
        self.action_space = cfg.action_space()
        self._k = np.zeros(0, dtype=np.int64)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Normalised action(s) for observation(s) (obs_dim,) or (n_envs, obs_dim).

        ``episode_start`` and the env's step counter as in :meth:`controllers.LQTPolicy.predict`:
        a sub-environment reset without ``episode_start`` is started on its new reference; one at
        another step than the calls the policy has seen is refused.

        Raises:
            ValueError: an observation of the wrong shape or with NaN/inf entries; an
                ``episode_start`` that is not (n_envs,) booleans.
            RuntimeError: a sub-environment at another step than the policy, or past the
                episode's end without ``episode_start``.
        """
        obs2, batched = self.reader.read(observation)
        check_observation(obs2)
        n = obs2.shape[0]
        given = check_episode_start(episode_start, n, batched)
        ctl = self.controller
        env_k = env_steps(self._steps, n)
        if self._k.size != n:
            self._k = np.zeros(n, dtype=np.int64)
            starts = np.ones(n, dtype=bool)
            ctl.drop_rows()
        else:
            starts = resync_starts(self._k, np.zeros(n, dtype=bool) if given is None else given, env_k)
        rows = np.flatnonzero(starts)
        for i in rows:
            ref = np.zeros(ctl.N + 1) if ctl.config.task == "regulate" else episode_reference(self._env, int(i))
            ctl.reset_row(int(i), ref)
            ctl.prepare(int(i))
        self._k[rows] = start_steps(env_k, rows, ctl.N)
        states = self.reader.estimate(obs2, starts)[:, :6]  # with an estimator: ẑ_{k|k} given y_0 … y_k
        u = np.empty(n)
        for i in range(n):
            k = int(self._k[i])
            if k >= ctl.N:
                raise RuntimeError(
                    f"sub-environment {i} is at step {k} but episodes have N = {ctl.N} steps; "
                    "pass episode_start at resets"
                )
            u[i] = ctl.control_row(i, k, states[i])
        self._k += 1
        return self.reader.act(u, batched), None

    def __repr__(self) -> str:
        return f"MPCPolicy({self.controller!r})"
