"""The finite-horizon optimum of either thermal model, with a certified lower bound.

Problem. For a reference ``r_0 … r_N`` and an initial state ``z_0 = [x_0; d_0]``, minimise the
cost the environment accounts (docs/model.md §2, eq. (25) without ``½``)

    J(u) = Σ_{k<N} (C1 x_k − r_k)ᵀQ(C1 x_k − r_k) + u_kᵀR u_k + Q1 Δd_k²   [+ Q_life Δa_k]   [+ Φ_N]
    Φ_N  = (C1 x_N − r_N)ᵀS̄_N(C1 x_N − r_N) + P̄_N (A3 x_N + (A4 − 1) d_N)²

(``task="regulate"``: ``x_kᵀQx_k`` and ``x_NᵀS̄_N x_N``; ``Φ_N`` iff ``config.terminal_cost``)
over ``|u_k| ≤ ū = config.action_limit`` subject to the simulated model of
:class:`ema_env.EMAModel`:

    x_{k+1} = A1 x_k + A2 d_k + B1 u_k                                   (plant, exact ZOH)
    "linear": d_{k+1} = A3 x_k + A4 d_k + B2 u_k                         (eq. (3) + B2, exact)
    "abs":    d_{k+1} = A4 d_k + Σ_{j<n} iw_j |ix_jᵀ x_k + iu_j u_k|     (eq. (43), A2 = 0)

The ``"abs"`` heat is the environment's own composite Gauss-Legendre quadrature of
``R0 ∫ e^{T0(dt−s)} |i_m(s)| ds`` (:func:`ema_env.model.abs_quadrature`, ``n = 800`` nodes
``j`` per sample). It is not linear; the problem is solved through a convex relaxation.

Relaxation ("abs"). Partition the nodes of each sample ``k`` into consecutive groups ``g``
("panels"). The signed group sum ``g_{k,g} = Σ_{j∈g} iw_j (ix_jᵀx_k + iu_j u_k)`` is linear in
``(x_k, u_k)``. With new variables ``t_{k,g}``

    t_{k,g} ≥ g_{k,g},  t_{k,g} ≥ −g_{k,g},   d_{k+1} = A4 d_k + Σ_g t_{k,g}

every true trajectory is feasible (take ``t_{k,g} = Σ_{j∈g} iw_j |…| ≥ |g_{k,g}|``: the
triangle inequality, ``iw_j > 0``) and has the same cost, so the QP minimum is a **lower bound
of the true optimum of the environment's model** (not of an idealised integral). With one node
per group the relaxation is exact where heat is costly. The plan's inputs, simulated with the
env's own ``config.model.step`` and costed with :func:`ema_env.cost.stage_utility` /
:func:`ema_env.cost.terminal_cost` exactly as the environment does, give an **upper bound**;
``gap = (UB − LB) / |LB|`` (absolute below ``|LB| = 1e-12``); ``LB ≥ 0`` since the cost is a sum
of quadratic forms with positive semidefinite weights. The bound is tight when heat costs (``Δd_k ≥ 0``, e.g. ``d_0 ≥ 0``
and ``T0 ≥ 0``); a terminal ``Δd_N`` of the wrong sign can make heat attractive at the end,
which the relaxation exploits (a gap that refinement cannot close: it is reported).

Refinement. ``panels=None`` (default): adaptive. Start with one group per sample and, after
each solve, split the groups whose slack ``Σ_{j∈g} iw_j|i_j| − |Σ_{j∈g} iw_j i_j|`` at the
plan costs most, at the sign changes of the plan's current (plus a few nodes either side),
until the gap is below ``gap_tol`` (the first grouping is pre-split the same way from the exact
LQT's plan). The current of the EMA changes sign within few samples, so this keeps 1.00-1.2
groups per sample on the held-out episodes (one or two solves) where a uniform grouping needs
16-200. ``panels=P`` (an int):
``P`` equal groups per sample, doubled until the gap is met (at ``P = n`` the relaxation is the
model itself). ``"linear"``: no relaxation (the heat row is the exact ``A3, B2`` one); one solve,
and ``LB = UB`` to solver accuracy: the result is the exact LQT's cost (:mod:`controllers.exact`)
when the input bound is inactive, and the bounded optimum when it is not.

Solver. The QP is sparse (states are variables: a banded chain of ~``N·(7 + groups)``
variables) and is solved by Clarabel, an interior-point method for convex conic programs: it
solves convex QPs to high relative accuracy in a few tens of iterations whatever the
conditioning of the long horizon (first-order methods such as OSQP/ADMM stall at 1e-3-1e-4
on this chain, and a general NLP solver would neither exploit convexity nor return a
certificate), its sparse LDLᵀ factorisation handles the banded KKT system in ``O(N)`` time and
memory, and it returns primal and dual iterates. One thread; temperatures in millikelvin and
the objective divided by a rough size of the optimum (the linear model's exact LQT cost), so
that the solver sees a well-scaled problem.

Insulation ageing (``config.weights.Q_life > 0``). The stage utility gains ``Q_life Δa_k``,
``Δa_k = dt (e^{c d_{k+1}} − 1)``, ``c = ln 2 / h`` (``h = life_halving``; docs/model.md §2), a
convex function of ``d_{k+1}``, so the problem stays convex. Its epigraphs are exponential cones
(:func:`controllers._qp.add_ageing`): ``τ_k ≥ e^{c (d_{k+1} − ρ_k)}`` as
``(c (d_{k+1} − ρ_k), 1, τ_k) ∈ K_exp`` (``y e^{x/y} ≤ z``) and the objective gains
``Q_life dt Σ_k (e^{c ρ_k} τ_k − 1)``; the shift ``ρ_k`` (the exact LQT's plan simulated on the model
for the first solve, then the last solve's temperatures) keeps ``τ_k ≈ 1``, without which Clarabel
stalled on refined ``"abs"`` budget problems. On ``"abs"`` the relaxation
is still a lower bound of the model (a true trajectory with ``t = Σ iw|i|`` and ``τ_k = e^{c d_{k+1}}``
is feasible at its own cost); the higher the heat's price, the more the plan is worth a current
that changes sign inside a group, and the more groups the refinement needs. Lower bound: the tangent of the term at the solver's temperatures ``d̂``,
``Q_life dt (e^{c d̂} − 1 + c e^{c d̂} (d − d̂))``, is below the term everywhere (convexity); the QP
with that linear term in place of the cones has a minimum ``≤`` the true one, and the certificate
above (unchanged) bounds it from below by weak duality. At the solver's optimum that QP has the same
KKT point (the cone's multiplier is the tangent's slope), so the bound is as tight as without ageing.
The costate bound of the certificate uses ``UB − Q_life · A_min`` for the heat, ``A_min`` a lower
bound of ``Σ Δa_k`` (``Σ min(0, dt(e^{c A4^{k+1} d_0} − 1))`` on ``"abs"``, ``−N dt`` on the linear
model, where a current can cool the winding), and ``LB ≥ Q_life A_min`` replaces ``LB ≥ 0``. The
grouping is refined with the heat's price including the ageing of every later step,
``p_k = Σ_{j≥k} A4^{j−k} Q_life dt c e^{c d_{j+1}}`` (heat at ``k`` raises ``d_{j+1}`` by ``A4^{j−k}``).
Without the term (``Q_life = 0``, no budget) the QP above is assembled and solved exactly as before.

Polish (``"abs"``, ``Q_life > 0``, no budget, the whole episode solved). At a high heat price the
relaxation's plan lets its current change sign inside node groups, where the model heats more than
the relaxation: its simulated cost can stay far above the optimum while refinement moves the
ringing elsewhere. From solve :data:`POLISH_AFTER` on, while the gap is open, the best plan so far
is therefore also polished: :data:`POLISH_ITERATIONS` more reweightings of the iteratively
reweighted LQ tracker of :mod:`controllers.reweighted` on the model's own 800 nodes per sample
(no groups; its majoriser of ``|i|`` held below :data:`POLISH_FLOOR`), started from that plan. The
polished plan, clipped and simulated, is one more upper bound; the lower bound is unchanged.

Long horizons (``"abs"``, ``Q_life > 0``, ``Q1 = 0``, no budget). On a long episode whose
reference is constant after a transient (the paper's Fig. 3: 300 000 steps) the whole problem is
too large for Clarabel to solve accurately (it stalls with several GB), yet after the transient
the plan only holds the load, with a holding current of one sign. So Clarabel solves the first
``K`` steps (``horizon``; by default :data:`TAIL_HORIZON` when ``N > 2K`` and the reference is
constant from step ``K``) and the tail ``K … N`` is the plant's exact LQ tracker with each
sample's heat priced linearly, ``π_k · sign_k (Gᵀx_k + h u_k)`` (one node group; ``π_k`` the
heat's price at the last plan's temperatures, ``sign_k`` its current's sign): the Riccati gains
are the plant tracker's, the feed-forward gains the price's terms
(:func:`controllers._qp.priced_tail`). Its value ``x_KᵀP_Kx_K − 2v_Kᵀx_K`` and the tail's price of
``d_K``, ``A4 π_K``, are the truncated problem's terminal cost; the plan is its ``K`` inputs, then
the tail's closed loop from the simulated ``x_K``. The **lower bound is certified on the whole
episode's problem** (every sample after ``K`` one node group): weak duality holds at any point, so
the certificate above is rebuilt at the plan itself (its states, ``t_g = |g_g|``, the relaxation's
temperatures; group multipliers the sign of the group's heat, or the solver's at the head's kinks),
exactly as valid as at a solver's point and tight where the plan is near the optimum. Each solve
re-prices the tail at the last plan; the upper bound is the plan simulated, as always.

Sign-pattern cuts (``"abs"``, budget form, adaptive refinement). The relaxation above misses the
heat of a current that changes sign inside a group; splitting the group is one remedy, a **cut**
another: for any signs ``σ_j ∈ {−1, 1}``, ``Σ_{j∈g} iw_j |i_j| ≥ Σ_{j∈g} iw_j σ_j i_j``, so the row
``t_{k,g} ≥ Σ_{j∈g} iw_j σ_j (ix_jᵀx_k + iu_j u_k)`` keeps every true trajectory feasible at its own
cost (the relaxation is still a lower bound of the model). With ``σ`` the signs of a plan's
current the cut is exact at that plan, and near it misses only the heat of the nodes whose sign
flips, which carry little current (:class:`controllers._qp.Cuts`). A cut is one row, a group two
rows and a variable, so the budget form keeps one group per sample and refines by adding the
plan's cut to the samples whose slack costs most (:func:`controllers._qp.refine_cuts`, the rule of
the splits); the certificate scales the multipliers of a group's rows (its two and its cuts) so
that they sum to the group's heat price. Its solves start with :data:`BUDGET_SOLVER_FIRST`
(Clarabel's tolerances loosened to 1e-6): on a budget that binds hard the last two digits cost as
many iterations as the rest, and the certificate is rebuilt at whatever point the solver returns.
Where Clarabel fails with cuts at every scale of :data:`AGEING_SCALES`, the budget is solved again
by splits.

Budget form (``life_budget=B``). ``min J₀(u)`` — the cost without the ageing term (tracking,
input, ``Q1``, ``Φ_N`` as configured; the config's ``Q_life`` is not used) — subject to
``Σ_k Δa_k ≤ B`` (s at ambient): the cones without their objective term and one row
``(1/N) Σ_k e^{c ρ_k} τ_k ≤ 1 + B/(N dt)``. Lower bound by Lagrangian duality: for every ``μ ≥ 0``,
``min_{A(u) ≤ B} J₀ ≥ min_u [J₀ + μ A(u)] − μ B``; with ``μ`` the solver's multiplier of the budget
row, the inner minimum is the ``Q_life = μ`` problem, bounded by the same tangent certificate.
Upper bound: ``J₀`` of the simulated plan **if it meets the budget in simulation**. On ``"abs"`` the
relaxation's temperature is below the simulated one where the current changes sign inside a group,
and the solver meets its row to a tolerance, so a plan can age a little more than ``B``; then the
budget solved for is lowered to ``B − 1.1·(A_sim − B_solved)`` (and ``1e-9`` relative) and solved
again with the refined relaxation (raised back towards ``B`` as the excess shrinks), within
``max_solves``. While that excess is above :data:`BUDGET_REFINE_FIRST` × ``B`` the relaxation is
far from the model (e.g. at ``Q1 = 0``, where the first grouping has one group per sample and a
current that rings inside a sample heats the winding unseen) and only the relaxation is refined: a
budget tightened by such an excess binds far too hard, and Clarabel stalled on it. The
refinement prices heat at least at ``max(|LB|, UB) / |B|`` per unit of ageing (the price at which
an error of the relaxation's ageing relative to ``B`` costs as much relative to the cost). A
``B`` that the solver proves infeasible (for the relaxation too) is a
``ValueError`` with the ageing of a plan of least ageing (the problem with the ageing weighted 1e6
times the rest). The result's ``life_multiplier`` is ``μ``, ``ageing`` the plan's ``Σ Δa_k``.

Verification (as :func:`controllers.solve_dare` verifies its solutions): the solver status; the
objective re-evaluated here at the returned point; the primal residuals; and the lower bound is
not the solver's dual objective but the dual value of a **dual-feasible point rebuilt here**
from the returned primal (and the solver's group multipliers) by an exact backward costate
recursion (:func:`controllers._qp.certify`): by weak duality it bounds the QP minimum from
below whatever the solver's accuracy. ``LB ≤ UB`` is checked.

    from controllers.optimal import solve_optimal
    env = gym.make("EMADegradation-v0", thermal_model="abs", terminal_cost=True)
    env.reset(seed=0)
    res = solve_optimal(env)            # reference and z_0 of the env's current episode
    res.lower_bound, res.upper_bound, res.gap, res.u
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ema_env.config import EnvConfig, env_config
from ema_env.cost import stage_utility, terminal_cost
from ema_env.insulation import ageing_increment, ageing_rate
from ema_env.model import abs_quadrature
from ema_env.validate import reference_samples

from . import _qp
from .exact import exact_design, riccati_gains
from .problem import plant_lq, tracking_terms
from .reweighted import ReweightedTail

__all__ = ["AGEING_SCALES", "BUDGET_MAX_SOLVES", "BUDGET_REFINE_FIRST", "BUDGET_SOLVER_FIRST", "OptimalControlError", "OptimalResult", "SolverStats", "SOLVER_LADDER", "solve_optimal", "simulate_inputs",
           "resolve_source", "TAIL_HORIZON", "POLISH_AFTER", "POLISH_ITERATIONS",
           "POLISH_FLOOR"]


class OptimalControlError(RuntimeError):
    """The optimum could not be computed or certified (the message names what failed: the
    solver's status, the verification that did not pass, or the gap reached).

    ``result`` holds the last :class:`OptimalResult` when there is one (a gap above the
    tolerance: its bounds are still valid), else ``None``."""

    def __init__(self, message: str, result: OptimalResult | None = None) -> None:
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class SolverStats:
    """Statistics of the last QP solved (Clarabel)."""

    status: str
    iterations: int
    solve_time: float  # s, Clarabel's own
    setup_time: float  # s, assembly + Clarabel set-up (equilibration, ordering, symbolic LDL)
    n_variables: int
    n_constraints: int
    n_equalities: int
    nnz_kkt_factor: int  # nonzeros of the LDLᵀ factor (0 if not reported)
    primal_residual: float  # solver's (scaled-problem) residuals
    dual_residual: float
    duality_gap_rel: float
    max_constraint_violation: float  # recomputed here: max |A_eq w − b_eq|, max (A_in w − b_in)_+
    objective_check: float  # |solver objective − objective recomputed here| / max(1, |objective|)
    solver_dual_objective: float  # natural units
    certificate_deficit: float  # natural units paid by the bound for heat of negative price (0 normally)


@dataclass(frozen=True, eq=False)
class OptimalResult:
    """The certified finite-horizon optimum (module docstring).

    Attributes:
        lower_bound: certified lower bound of the optimal ``J`` (natural units).
        upper_bound: ``J`` of the plan's inputs simulated with the env's model and cost.
        gap: ``(upper_bound − lower_bound) / |lower_bound|`` (absolute if ``|lower_bound| < 1e-12``).
        u: (N,) the plan's inputs in rad (clipped to ``±action_limit``).
        z: (N + 1, 6) the plan's states simulated by ``config.model.step``.
        z_qp: (N + 1, 6) the QP's states (``d`` of the relaxation: ``≤`` the simulated one); with a
            truncated horizon (``horizon < N``) those of the point the bound is certified at; for a
            polished plan (module docstring, "Polish") those of the solve it was polished from.
        qp_value: the QP's objective at the returned point (≥ lower_bound; for a polished plan, at
            the point of the solve it was polished from).
        thermal_model: ``"linear"`` or ``"abs"``.
        panels: groups per sample: the uniform count, or the maximum over samples (adaptive).
        n_groups: total number of groups (``"abs"``; 0 for ``"linear"``).
        stats: :class:`SolverStats` of the last solve.
        history: one dict per solve (groups, cuts in the budget form on ``"abs"``, LB, UB, gap, times).
        total_time: wall time of :func:`solve_optimal`, s.
        reference, z0: the episode solved.
        ageing: ``Σ_k Δa_k`` of the simulated plan (s at ambient), whatever ``Q_life``.
        life_budget: the budget ``B`` of the budget form (s at ambient), else None.
        life_multiplier: the budget form's multiplier ``μ ≥ 0`` of ``Σ Δa_k ≤ B`` (1/s; 0 when
            the budget is slack), else None.
        horizon: the steps ``K`` solved by Clarabel (``N``: the whole episode; ``K < N``: the
            truncated horizon of "Long horizons", the plan's later inputs from the priced tail).
    """

    lower_bound: float
    upper_bound: float
    gap: float
    u: np.ndarray
    z: np.ndarray
    z_qp: np.ndarray
    qp_value: float
    thermal_model: str
    panels: int
    n_groups: int
    stats: SolverStats
    history: list = field(default_factory=list)
    total_time: float = 0.0
    reference: np.ndarray | None = None
    z0: np.ndarray | None = None
    ageing: float = 0.0
    life_budget: float | None = None
    life_multiplier: float | None = None
    horizon: int | None = None


# ----------------------------------------------------------------------------- inputs
def resolve_source(source: Any) -> tuple[EnvConfig, Any]:
    """``(config, unwrapped env or None)`` from an :class:`EnvConfig` or a single
    ``EMADegradation-v0`` env (:func:`ema_env.config.env_config`).

    Raises:
        ValueError: if ``source`` is neither.
    """
    config = env_config(source, "config_or_env")
    return config, (None if isinstance(source, EnvConfig) else getattr(source, "unwrapped", None))


def _episode(config: EnvConfig, env: Any, reference: Any, z0: Any) -> tuple[np.ndarray, np.ndarray]:
    """The reference ``r_0 … r_N`` and ``z_0`` (module docstring of :func:`solve_optimal`)."""
    N = config.episode_steps
    if reference is None and env is not None and config.task == "track":
        traj = getattr(env, "reference_trajectory", None)
        if traj is None:
            raise ValueError("reference: the env has not been reset; reset it or pass reference")
        reference = np.asarray(traj, dtype=np.float64).reshape(-1)
    if z0 is None and env is not None:
        if getattr(env, "state", None) is None:
            raise ValueError("z0: the env has not been reset; reset it or pass z0")
        if getattr(env, "elapsed_steps", 0) != 0:
            raise ValueError(
                f"z0: the env has taken {env.elapsed_steps} steps of its episode; pass z0 (and "
                "reference) explicitly, or solve right after reset"
            )
        z0 = env.state
    if config.task == "regulate":
        if reference is not None:
            raise ValueError("reference must be None for task='regulate' (the reference is zero)")
        r = np.zeros(N + 1)
    else:
        if reference is None:
            raise ValueError(
                f"reference is required with an EnvConfig and task='track': r_0 … r_N, "
                f"N + 1 = {N + 1} samples"
            )
        r = reference_samples("reference", reference, N + 1)[: N + 1]
    if z0 is None:
        raise ValueError("z0 is required with an EnvConfig: the initial state [i_m, θ_m, ω_m, θ_l, ω_l, d] (6,)")
    try:
        z = np.array(z0, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"z0 must be 6 finite numbers, got {z0!r}") from None
    if z.shape != (6,) or not np.all(np.isfinite(z)):
        raise ValueError(f"z0 must be 6 finite numbers [i_m, θ_m, ω_m, θ_l, ω_l, d], got {z0!r}")
    return r, z


def simulate_inputs(config: EnvConfig, u: np.ndarray, reference: np.ndarray, z0: np.ndarray):
    """Apply the inputs ``u`` (N,) in rad from ``z0`` with the env's model, step by step
    (``config.model.step``), and cost them as the env does: ``stage_utility`` per step and,
    iff ``config.terminal_cost``, ``terminal_cost`` at ``N``.

    Returns ``(J, Z (N + 1, 6), stage utilities (N,))``.
    """
    model = config.model
    N = u.size
    Z = np.empty((N + 1, 6))
    Z[0] = z0
    z = Z[0]
    step = model.step
    for k in range(N):
        z = step(z, float(u[k]))
        Z[k + 1] = z
    U = stage_utility(config.weights, model, Z[:-1], u, reference[:N], Z[1:])[0]
    return _cost(config, Z, u, reference), Z, U


def _cost(config: EnvConfig, Z: np.ndarray, u: np.ndarray, reference: np.ndarray) -> float:
    """``J`` of a simulated trajectory, with the env's cost functions."""
    N = u.size
    U = stage_utility(config.weights, config.model, Z[:-1], u, reference[:N], Z[1:])[0]
    J = float(np.sum(U))
    if config.terminal_cost:
        J += float(terminal_cost(config.weights, config.model, Z[-1], reference[N])[0])
    return J


def _gap(lb: float, ub: float) -> float:
    if abs(lb) < 1e-12:
        return ub - lb
    return (ub - lb) / abs(lb)


# ----------------------------------------------------------------------------- solver
def _clarabel(qp: _qp.QPData, settings: dict[str, Any]):
    import clarabel

    t0 = time.perf_counter()
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.max_threads = 1
    st.presolve_enable = False  # keep the rows as assembled (the certificate maps them)
    for key, val in settings.items():
        if not hasattr(st, key):
            raise ValueError(f"solver_settings: Clarabel has no setting {key!r}")
        setattr(st, key, val)
    cones = [clarabel.ZeroConeT(qp.n_eq), clarabel.NonnegativeConeT(qp.n_in)]
    if qp.n_budget:
        cones.append(clarabel.NonnegativeConeT(qp.n_budget))
    if qp.n_exp:
        cones += [clarabel.ExponentialConeT() for _ in range(qp.n_exp)]
    solver = clarabel.DefaultSolver(sp.triu(qp.P, format="csc"), qp.q, qp.A, qp.b, cones, st)
    setup = time.perf_counter() - t0
    sol = solver.solve()
    info = solver.get_info()
    try:
        nnzL = int(info.linsolver.nnzL)
    except AttributeError:  # pragma: no cover
        nnzL = 0
    return sol, info, setup, nnzL


_OK = ("Solved", "AlmostSolved")
#: A status whose point is certified anyway when its residuals are at most :data:`USABLE_RESIDUAL`
#: (Clarabel stopped short of its own duality-gap test): nothing of the solver's is trusted for
#: the result (the lower bound is the certificate's dual-feasible point, the upper bound the
#: simulated plan, the gap tested as for any solve), so a point that is not good enough only
#: leaves a gap, which the grouping's refinement and the next settings then work on; its
#: temperatures do not become the cones' next shift.
_USABLE = ("InsufficientProgress",)
USABLE_RESIDUAL = 1e-6


def _usable(status: str, sol: Any, info: Any) -> bool:
    """Whether a solve that ended with ``status`` gives a point to certify (:data:`_OK`, or
    :data:`_USABLE` with small residuals and a finite point)."""
    if status in _OK:
        return True
    return (status in _USABLE and float(info.res_primal) <= USABLE_RESIDUAL
            and float(info.res_dual) <= USABLE_RESIDUAL
            and bool(np.all(np.isfinite(np.asarray(sol.x, dtype=np.float64)))))

#: Clarabel settings tried in turn by :func:`solve_optimal`: the fast one first; the next when a
#: solve fails (e.g. ``InsufficientProgress``) or its point leaves a gap the grouping cannot close.
#: Each was needed by some held-out episode of the ``abs`` model at ``Q1 = 1e5``; the last (more
#: equilibration passes than Clarabel's default 10) by ``heldout_square_02`` with Clarabel 0.11.1,
#: where the four others stop at ``InsufficientProgress``.
SOLVER_LADDER: tuple[dict[str, Any], ...] = (
    {"iterative_refinement_enable": False},
    {"iterative_refinement_enable": True},
    {"iterative_refinement_enable": False, "max_step_fraction": 0.9},
    {"iterative_refinement_enable": True, "max_step_fraction": 0.9},
    {"iterative_refinement_enable": True, "equilibrate_max_iter": 50},
)

#: Budget form on ``"abs"``: the setting tried before :data:`SOLVER_LADDER` (module docstring,
#: "Sign-pattern cuts"):
#: Clarabel's tolerances loosened from 1e-8 to these. On a budget that binds hard its last
#: digits cost as many iterations as the rest; the certificate does not rest on them (it is
#: rebuilt at the point, whatever its accuracy).
BUDGET_SOLVER_FIRST: dict[str, Any] = {"iterative_refinement_enable": False, "tol_gap_abs": 1e-6,
                                       "tol_gap_rel": 1e-6, "tol_feas": 1e-7}


def _status_name(status: Any) -> str:
    s = str(status)
    return s.split(".")[-1]


_INFEASIBLE = ("PrimalInfeasible", "AlmostPrimalInfeasible")


def _life_budget(value: Any) -> float | None:
    """``life_budget`` validated: None or a finite real (s at ambient).

    Raises:
        ValueError: if it is neither.
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(
        float(value)
    ):
        raise ValueError(f"life_budget must be None or a finite number of seconds at ambient, got {value!r}")
    return float(value)


def _plan_ageing(Z_or_d: np.ndarray, dt: float, halving: float) -> float:
    """``Σ_k Δa_k`` (s at ambient) of a trajectory: states (N + 1, 6) or temperatures (N + 1,)."""
    d = Z_or_d[:, 5] if Z_or_d.ndim == 2 else Z_or_d
    return float(np.sum(ageing_increment(d[1:], dt, halving)))


def _ageing_steps_min(abs_model: bool, a4: float, d0: float, N: int, dt: float, c: float) -> np.ndarray:
    """Lower bounds of each ``Δa_k`` over every input: ``"abs"`` heat is ≥ 0, so ``d_{k+1} ≥
    A4^{k+1} d_0`` (the winding without current); on the linear model ``Δa_k > −dt``."""
    if not abs_model:
        return np.full(N, -dt)
    return dt * np.expm1(c * _qp.passive_temperatures(d0, a4, N))


def _ageing_floor(abs_model: bool, a4: float, d0: float, N: int, dt: float, c: float) -> float:
    """``Σ_k min(0, ·)`` of :func:`_ageing_steps_min`: a lower bound ``≤ 0`` of ``Σ_k Δa_k``."""
    return float(np.sum(np.minimum(0.0, _ageing_steps_min(abs_model, a4, d0, N, dt, c))))


def _least_ageing(qp: _qp.QPData, config: EnvConfig, r: np.ndarray, z0: np.ndarray, dt: float, c: float,
                  u_max: float) -> float | None:
    """The simulated ``Σ Δa_k`` of a plan of least ageing (an ageing that is reachable, within
    round-off of the least on the linear model): the problem with the ageing weighted 1e6 times
    the rest of the cost, so the ageing dominates and the quadratic terms keep it well posed.
    None if that solve fails."""
    base = qp.base
    aq = _qp.add_ageing(base, 1e6 * base.scale / (base.N * dt), dt, c, None,
                        _qp.passive_temperatures(z0[5], base.A4, base.N))
    try:
        sol, _, _, _ = _clarabel(aq, {"iterative_refinement_enable": True})
    except Exception:  # pragma: no cover - the message stays useful without it
        return None
    if _status_name(sol.status) not in _OK:
        return None
    u = np.clip(np.asarray(sol.x, dtype=np.float64)[aq.ou : aq.oe], -u_max, u_max)
    return _plan_ageing(_qp.fast_states(config.model, u, z0), dt, config.weights.life_halving)


#: Budget form: a plan that exceeds the budget solved for by more than this fraction of the budget
#: refines the grouping without tightening the budget (module docstring).
BUDGET_REFINE_FIRST = 1e-2
#: Budget form: the default ``max_solves``.
BUDGET_MAX_SOLVES = 12


def _tighten(budget: float, solved: float, age_sim: float, dt: float) -> float:
    """The budget to solve for next when the plan solved for ``solved`` ages ``age_sim`` (> the
    budget ``B``, through the relaxation's slack on ``"abs"`` or the solver's tolerance): ``B``
    less 1.1 times that excess (and 1e-9 relative), so that the next plan meets ``B``; back
    towards ``B`` when the excess shrinks."""
    return budget - max(0.0, 1.1 * (age_sim - solved)) - 1e-9 * max(abs(budget), dt)


def _budget_infeasible(qp: _qp.QPData, config: EnvConfig, r: np.ndarray, z0: np.ndarray, budget: float, dt: float,
                       c: float, u_max: float) -> ValueError:
    """The error for a ``life_budget`` the solver proved infeasible (even for the relaxation on
    ``"abs"``), with the ageing of a plan of least ageing (:func:`_least_ageing`)."""
    least = _least_ageing(qp, config, r, z0, dt, c, u_max)
    msg = (f"life_budget={budget:g} s is infeasible: no input within ±action_limit={u_max:g} ages the winding "
           "that little on this episode")
    if least is not None:
        msg += f"; the least extra ageing reachable is about {least:.6g} s at ambient (a plan reaches it)"
    return ValueError(msg)


#: The scales of the ageing's variables (:func:`controllers._qp.add_ageing`) tried in turn by
#: :func:`solve_optimal` with the ageing in the problem: the automatic one
#: (:func:`controllers._qp.ageing_scale`), then fixed ones (one that an earlier attempt used for
#: every solve is skipped). Clarabel's success on these problems
#: depends on the scale, and not monotonically: on the held-out episodes of the ``abs`` model at
#: ``Q_life`` 1e3-1e7 each scale solved some that another did not.
AGEING_SCALES: tuple[float | None, ...] = (None, 1e3, 1.0)

#: The polish of the plan ("Polish" in the module docstring): from the solve of this index on (the
#: refinement alone certifies most episodes within it), reweightings per solve, and the current
#: below which the majoriser of ``|i|`` is held (A).
POLISH_AFTER = 2
POLISH_ITERATIONS = 25
POLISH_FLOOR = 1e-4

#: The horizon solved by Clarabel in a long episode ("Long horizons" in the module docstring).
TAIL_HORIZON = 3000


def _tail_eligible(abs_model: bool, q_life: float, q1: float, budget: float | None) -> bool:
    """Whether "Long horizons" applies: the ``"abs"`` model with the ageing in the cost, ``Q1 = 0``
    (the tail's tracker has no ``Δd²`` term) and no budget (one row couples every step)."""
    return abs_model and q_life > 0.0 and q1 == 0.0 and budget is None


def _horizon(horizon: Any, r: np.ndarray, eligible: bool) -> int:
    """The horizon ``K`` solved: ``horizon`` (None: :data:`TAIL_HORIZON` when the episode is more
    than twice as long, its reference constant from there on and "Long horizons" applies, else
    ``N``), at most ``N = r.size − 1``."""
    N = r.size - 1
    if horizon is None:
        K = TAIL_HORIZON
        return K if eligible and N > 2 * K and bool(np.all(r[K:] == r[K])) else N
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be None (automatic) or an integer >= 1, got {horizon!r}")
    if horizon < N and not eligible:
        raise ValueError(
            f"horizon={horizon} < N = {N} needs thermal_model='abs', Q_life > 0, Q1 = 0 and no life_budget "
            "(solve_optimal's 'Long horizons'); pass None"
        )
    return min(int(horizon), N)


class _Tail:
    """The steps ``K … N`` of "Long horizons": the plant's exact LQ tracker (tracking and input
    weights, ``S̄_N`` iff ``config.terminal_cost``) with each sample's heat priced linearly."""

    def __init__(self, config: EnvConfig, r: np.ndarray, K: int, quad: tuple[np.ndarray, np.ndarray, np.ndarray]):
        model, w = config.model, config.weights
        if not config.terminal_cost:
            w = replace(w, S_N=np.zeros_like(w.S_N))
        lq = plant_lq(model, w)
        self.K, self.N = K, config.episode_steps
        self.A1, self.B1 = np.array(model.A1), np.array(model.B1[:, 0])
        self.gains = riccati_gains(lq, self.N - K)
        self.q, _, self.v_N, _ = tracking_terms(lq, r[K:])
        _, G, h = _qp.group_coefficients(_qp.uniform_grouping(1, quad[2].size, 1), *quad)
        self.G, self.h = G[0], float(h[0])

    def heat(self, Z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The signed heat ``Gᵀx_k + h u_k`` of the tail's samples of a plan (K)."""
        return Z[self.K : self.N, :5] @ self.G + self.h * u[self.K :]

    def value(self, price: np.ndarray, sign: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(P_K, v_K, f)``: the tail's value ``xᵀP_Kx − 2v_Kᵀx`` (+ const) and feed-forward with the
        heat of step ``k`` priced ``price_k · sign_k`` (``price``, ``sign``: (N − K,))."""
        v0, f = _qp.priced_tail(self.A1, self.B1, self.gains, self.q, self.v_N, price, sign, self.G, self.h)
        return self.gains[2], v0, f

    def inputs(self, x_K: np.ndarray, f: np.ndarray, u_max: float) -> np.ndarray:
        return _qp.tail_rollout(self.A1, self.B1, self.gains, f, x_K, u_max)


def solve_optimal(
    config_or_env: Any,
    reference: Any = None,
    z0: Any = None,
    *,
    panels: int | None = None,
    gap_tol: float = 1e-3,
    max_solves: int | None = None,
    solver_settings: dict[str, Any] | None = None,
    life_budget: Any = None,
    horizon: int | None = None,
) -> OptimalResult:
    """Certified finite-horizon optimum of the environment's cost on its own model.

    With ``config.weights.Q_life > 0`` the cost is the env's, ageing term included (module
    docstring, "Insulation ageing"). With ``life_budget=B`` it is the **budget form**: the least
    cost *without* the ageing term (tracking, input and the ``Q1`` term as configured, ``Φ_N`` as
    configured; the config's ``Q_life`` is ignored) subject to ``Σ_k Δa_k ≤ B`` on the simulated
    plan.

    Args:
        config_or_env: an :class:`ema_env.config.EnvConfig` or an ``EMADegradation-v0`` env
            (its ``.unwrapped.config``). Model, thermal model, weights, ``terminal_cost``,
            ``action_limit`` and ``N = episode_steps`` come from it.
        reference: ``r_0 … r_N`` (≥ N + 1 samples; the first N + 1 are used), for
            ``task="track"``. Default: from an env, its current episode's
            ``reference_trajectory``; with a config it is required. Must be None for
            ``task="regulate"`` with a config.
        z0: initial state (6,). Default: from an env, its state right after ``reset`` (an env
            that has stepped is refused); with a config it is required.
        panels: ``None`` (adaptive grouping, default) or the initial number of equal node groups
            per sample, ``1 ≤ panels ≤`` the quadrature's node count (800), doubled while the
            gap exceeds ``gap_tol``. Ignored by ``thermal_model="linear"``.
        gap_tol: required relative gap ``(UB − LB)/|LB|``, > 0.
        max_solves: at most this many QP solves (refinements + 1), ≥ 1; None (default): 8, or
            :data:`BUDGET_MAX_SOLVES` for the budget form (its tightened budgets take more).
        solver_settings: extra Clarabel settings (e.g. ``{"tol_gap_rel": 1e-10}``), applied on
            top of each of :data:`SOLVER_LADDER`'s settings (tried in turn when a solve fails or
            leaves a gap the grouping cannot close).
        life_budget: ``None`` (default), or the budget ``B`` of the extra insulation ageing
            ``Σ_k Δa_k`` in seconds at ambient (a finite real; negative budgets are reachable on
            the linear thermal model, whose currents can cool the winding).
        horizon: the steps ``K`` Clarabel solves ("Long horizons" in the module docstring):
            None (default: automatic), or an integer ``≥ 1`` (``≥ N``: the whole episode; ``< N``
            only where "Long horizons" applies).

    Returns:
        :class:`OptimalResult` (``ageing``: the plan's ``Σ Δa_k``; budget form:
        ``life_budget``, ``life_multiplier`` μ; ``lower_bound``/``upper_bound`` bound the cost
        without ageing, and the plan meets the budget in simulation).

    Raises:
        ValueError: an invalid argument (named; also a ``horizon < N`` where "Long horizons"
            does not apply), or a ``life_budget`` below the least ageing any
            input within ``±action_limit`` reaches on the episode (the message gives it).
        OptimalControlError: the solver failed with every setting of :data:`SOLVER_LADDER`
            (status named), a verification failed, or the gap is above ``gap_tol`` after
            ``max_solves`` solves or with nothing left to refine or to solve more carefully
            (budget form: also when no plan met the budget in simulation, ``gap = inf``). With
            the ageing in the problem, only after each of :data:`AGEING_SCALES` (the last error;
            the budget form on ``"abs"``: each, with cuts and then with splits).
    """
    t_start = time.perf_counter()
    source = resolve_source(config_or_env)
    config = source[0]
    ageing = life_budget is not None or float(config.weights.Q_life) > 0.0
    if max_solves is None:
        max_solves = 8 if life_budget is None else BUDGET_MAX_SOLVES
    error: OptimalControlError | None = None
    # the budget form refines by cuts, and falls back to splits where Clarabel fails on every
    # scale with cuts (module docstring, "Sign-pattern cuts")
    for by_cuts in (True, False) if life_budget is not None else (False,):
        tried: list[set[float]] = []  # the scales each attempt's solves used
        for t_scale in AGEING_SCALES if ageing else (None,):
            if t_scale is not None and {float(t_scale)} in tried:
                continue  # (an earlier attempt solved at this scale throughout: the same solves again)
            used: set[float] = set()
            tried.append(used)
            try:
                res = _solve(source, reference, z0, panels, gap_tol, max_solves, solver_settings, life_budget,
                             t_scale, used, horizon, by_cuts)
            except OptimalControlError as exc:
                error = exc
                continue
            return OptimalResult(**{**res.__dict__, "total_time": time.perf_counter() - t_start})
    assert error is not None
    raise error


def _solve(source: tuple[EnvConfig, Any], reference: Any, z0: Any, panels: int | None, gap_tol: float, max_solves: int,
           solver_settings: dict[str, Any] | None, life_budget: Any, t_scale: float | None,
           used: set[float], horizon: Any = None, by_cuts: bool = False) -> OptimalResult:
    """:func:`solve_optimal` on ``source`` (:func:`resolve_source`'s ``(config, env)``) with the ageing's
    variables at the scale ``t_scale`` (None: automatic);
    the scales its solves used are added to ``used``. ``by_cuts``: the budget form on ``"abs"``
    refines by sign-pattern cuts, else by splits."""
    t_start = time.perf_counter()
    config, env = source
    if panels is not None:
        if isinstance(panels, bool) or not isinstance(panels, (int, np.integer)) or panels < 1:
            raise ValueError(f"panels must be None (adaptive) or an integer >= 1, got {panels!r}")
    if isinstance(gap_tol, bool) or not isinstance(gap_tol, (int, float, np.floating)) or not (
        math.isfinite(gap_tol) and gap_tol > 0
    ):
        raise ValueError(f"gap_tol must be a positive finite number, got {gap_tol!r}")
    if isinstance(max_solves, bool) or not isinstance(max_solves, (int, np.integer)) or max_solves < 1:
        raise ValueError(f"max_solves must be an integer >= 1, got {max_solves!r}")
    if solver_settings is not None and not isinstance(solver_settings, dict):
        raise ValueError(f"solver_settings must be a dict or None, got {type(solver_settings).__name__}")
    budget = _life_budget(life_budget)
    r, z0v = _episode(config, env, reference, z0)
    model, weights = config.model, config.weights
    N = config.episode_steps
    u_max = float(config.action_limit)
    abs_model = model.thermal_model == "abs"
    q1 = float(weights.Q1[0, 0])
    # Insulation ageing: its weight in the objective (0 in the budget form), whether the cones are
    # needed at all (else the QP is built and solved as without the term), the cost the plan is
    # charged (budget form: without ageing) and a lower bound of Σ Δa_k over every input.
    dt = float(model.dt)
    q_life = 0.0 if budget is not None else float(weights.Q_life)
    ageing_on = budget is not None or q_life > 0.0
    c_age = ageing_rate(weights.life_halving)
    a4 = float(model.A4[0, 0])
    cost_config = config if budget is None else replace(config, weights=replace(weights, Q_life=0.0))
    age_floor = _ageing_floor(abs_model, a4, float(z0v[5]), N, dt, c_age) if ageing_on else 0.0
    if budget is not None and abs_model:
        least = float(np.sum(_ageing_steps_min(True, a4, float(z0v[5]), N, dt, c_age)))
        if budget < least:
            raise ValueError(
                f"life_budget={budget:g} s is infeasible: on the 'abs' thermal model heat is never negative, so "
                f"the winding ages at least {least:.6g} s at ambient on this episode (its ageing without current)"
            )
    budget_solve = budget
    # Long horizons (module docstring): Clarabel solves steps 0 … K, the tail's tracker the rest
    K = _horizon(horizon, r, _tail_eligible(abs_model, q_life, q1, budget))

    # Objective scale: the linear model's exact LQT cost (cheap, same order as the optimum).
    lqt = exact_design(model, weights, r)
    scale = float(lqt.cost_to_go(z0v))
    if not math.isfinite(scale) or scale <= 1e-12:
        scale = 1.0

    # The exact LQT's clipped plan (linear model), simulated on the model on "abs": the pre-split and
    # the ageing's first temperatures both start from it (computed once)
    Zl = Ul = Z_lqt = None
    if (abs_model and panels is None) or ageing_on:
        Zl, Ul = _qp.lq_rollout(model, lqt, z0v, u_max)
        Z_lqt = _qp.fast_states(model, Ul, z0v) if abs_model else Zl

    presplit: dict[str, Any] = {}  # statistics of the abs pre-split, recorded with the first solve
    use_cuts = by_cuts and abs_model and panels is None and budget is not None
    cuts = _qp.Cuts.none() if use_cuts else None
    quad = None
    grouping = None
    n_nodes = 0
    if abs_model:
        _, ix, iu, iw = abs_quadrature(model.params, model.dt, model.abs_panels, model.abs_nodes)
        quad = (np.asarray(ix), np.asarray(iu), np.asarray(iw))
        n_nodes = iw.size
        if panels is not None and panels > n_nodes:
            raise ValueError(f"panels must be <= {n_nodes} (the quadrature's node count), got {panels}")
        grouping = _qp.uniform_grouping(K, n_nodes, 1 if panels is None else int(panels))
        if panels is None:
            # Pre-split where the exact LQT's plan (linear model, clipped) has costly slack: its
            # current rings where the optimum's does, which often saves a solve.
            t0 = time.perf_counter()
            weight = 2.0 * q1 * np.abs(np.diff(Z_lqt[:, 5])) + 1e-300
            if q_life > 0.0:
                weight = weight + _qp.ageing_price(Z_lqt[1:, 5], a4, q_life, dt, c_age)
            if use_cuts:
                cuts, est, n_split = _qp.refine_cuts(
                    grouping, cuts, Zl[:K, :5], Ul[:K], *quad, weight[:K], 0.1 * gap_tol * scale
                )
            else:
                grouping, est, n_split = _qp.refine_grouping(
                    grouping, Zl[:K, :5], Ul[:K], *quad, weight[:K], 0.1 * gap_tol * scale
                )
            presplit = {"presplit_time": time.perf_counter() - t0,
                        "presplit_cuts" if use_cuts else "presplit_groups": n_split,
                        "presplit_slack_estimate": est}
    # Solver settings, tried in order (SOLVER_LADDER): first iterative refinement of the KKT solves
    # off (2-3x faster here; the certificate holds at any point, a less accurate one only loosens
    # the bound), then more careful settings when a solve fails or leaves a gap that refining the
    # grouping cannot close. The caller's solver_settings apply on top of every rung.
    rung = 0
    ladder = (BUDGET_SOLVER_FIRST, *SOLVER_LADDER) if budget is not None and abs_model else SOLVER_LADDER
    d_ref = None
    tail = Z_tail = u_tail = None
    if ageing_on:
        # the cones are written around temperatures near the solution's (module docstring of _qp):
        # the exact LQT's clipped plan simulated on the model first, then the last solve's
        Z_tail, u_tail = Z_lqt, Ul
        d_ref = Z_tail[1 : K + 1, 5].copy()
    if K < N:
        tail = _Tail(config, r, K, quad)
    # Polish (module docstring): the reweighted tracker on the model's own nodes, from the best plan
    polisher = None
    if abs_model and q_life > 0.0 and budget is None and tail is None:
        polisher = ReweightedTail(cost_config, floor=POLISH_FLOOR, iterations=POLISH_ITERATIONS)

    history: list[dict[str, Any]] = []
    P_uniform = None if panels is None else int(panels)
    result = None
    best: OptimalResult | None = None  # the plan of least cost that meets the budget, so far
    best_lb = -math.inf
    for it in range(int(max_solves)):
        t0 = time.perf_counter()
        if tail is not None:
            # the tail's heat priced at the last plan's temperatures and signs (first: the LQT's)
            price = _qp.ageing_price(Z_tail[1:, 5], a4, q_life, dt, c_age)
            P_K, v_K, f_tail = tail.value(price[K:], np.where(tail.heat(Z_tail, u_tail) < 0.0, -1.0, 1.0))
        qp = _qp.build_qp(model, weights, r[: K + 1], z0v, config.terminal_cost and tail is None, u_max, scale,
                          grouping, quad, cuts)
        if tail is not None:
            qp = _qp.add_tail_value(qp, P_K, v_K, a4 * float(price[K]))
        if ageing_on:
            qp = _qp.add_ageing(qp, q_life, dt, c_age, budget_solve, d_ref, t_scale)
            used.add(qp.t_scale)
        t_build = time.perf_counter() - t0
        while True:
            sol, info, t_setup, nnzL = _clarabel(qp, {**ladder[rung], **(solver_settings or {})})
            status = _status_name(sol.status)
            if _usable(status, sol, info):
                break
            if budget is not None and status in _INFEASIBLE:
                if budget_solve < budget:
                    raise OptimalControlError(
                        f"life_budget={budget:g} s: no plan of the relaxation meets the budget tightened to "
                        f"{budget_solve:.10g} s so that the simulated plan meets it ({len(history)} solves)"
                    )
                raise _budget_infeasible(qp, config, r, z0v, budget, dt, c_age, u_max)
            if rung + 1 == len(ladder):
                hint = ""
                if budget is not None:
                    least = _least_ageing(qp, config, r, z0v, dt, c_age, u_max)
                    hint = (f"; life_budget={budget:g} s is close to or below the least extra ageing reachable"
                            + ("" if least is None else f", about {least:.6g} s at ambient")
                            + ", or binds so hard that the ageing must be accurate beyond the solver's reach: "
                            "a larger budget, or Q_life in the cost, solves")
                raise OptimalControlError(
                    f"Clarabel failed on the {model.thermal_model!r} QP (N = {N}, "
                    f"{qp.n_var} variables, {qp.n_eq + qp.n_in} constraints) with each of its "
                    f"{len(ladder)} settings (SOLVER_LADDER{' after BUDGET_SOLVER_FIRST' if len(ladder) > len(SOLVER_LADDER) else ''}): last status {status} after "
                    f"{info.iterations} iterations (primal residual {info.res_primal:.3g}, dual "
                    f"residual {info.res_dual:.3g}){hint}"
                )
            rung += 1
        w = np.asarray(sol.x, dtype=np.float64)
        zd = np.asarray(sol.z, dtype=np.float64)
        f_here = _qp.objective(qp, w)
        f_solver = float(sol.obj_val) + qp.const
        obj_check = abs(f_here - f_solver) / max(1.0, abs(f_here))
        if not (np.all(np.isfinite(w)) and obj_check < 1e-6):
            raise OptimalControlError(
                f"the solver's objective {f_solver!r} does not match the objective recomputed at its "
                f"point {f_here!r} (relative difference {obj_check:.3g})"
            )
        Aw = qp.A @ w
        viol = max(
            float(np.max(np.abs(Aw[: qp.n_eq] - qp.b[: qp.n_eq]))),
            float(np.max(Aw[qp.n_eq :] - qp.b[qp.n_eq :], initial=0.0)),
        )
        X, d_qp, U, _ = qp.unpack(w)
        u_plan = np.clip(U, -u_max, u_max)
        if ageing_on and status in _OK:
            d_ref = d_qp[1:].copy()
        t0 = time.perf_counter()
        if tail is not None:
            x_K = _qp.fast_states(model, u_plan, z0v)[K, :5]
            u_plan = np.concatenate([u_plan, tail.inputs(x_K, f_tail, u_max)])
        if abs_model:  # the final plan is re-simulated step by step below
            Z = _qp.fast_states(model, u_plan, z0v)
            J_ub = _cost(cost_config, Z, u_plan, r)
        else:
            J_ub, Z, _ = simulate_inputs(cost_config, u_plan, r, z0v)
        age_sim = _plan_ageing(Z, dt, weights.life_halving)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        mu = None
        if ageing_on:
            # The tangent of the ageing term at the QP's temperatures (an under-estimator) turns the
            # problem into a QP whose minimum is at most the true one; certify bounds it (weak
            # duality). Budget form: the same with the weight μ ≥ 0 (the solver's multiplier of the
            # budget row) bounds the Lagrangian, and LB = LB(Lagrangian) − μ B.
            if budget is None:
                w_age = q_life
            else:
                mu = max(0.0, float(zd[qp.n_eq + qp.n_in])) * scale / (N * dt)
                w_age = mu
            ub_c = J_ub + w_age * (age_sim if budget is not None else 0.0) - w_age * age_floor
            if tail is None:
                cqp = _qp.tangent_qp(qp, d_qp[1:], w_age, dt, c_age)
                cert = _qp.certify(cqp, w[: cqp.n_var], zd[: cqp.n_eq + cqp.n_in], ub_c / scale, q1)
            else:
                # the whole episode's QP, certified at the plan (its relaxed point; the solver's
                # multipliers at the head's kinks): weak duality holds at any point
                full = _qp.build_qp(model, weights, r, z0v, config.terminal_cost, u_max, scale,
                                    _qp.extend_grouping(grouping, N), quad, constraints=False)
                w_full, z_full, d_rel = _qp.certify_point(full, Z, u_plan, zd, grouping.n_groups, qp.n_eq)
                cqp = _qp.tangent_qp(full, d_rel[1:], w_age, dt, c_age)
                cert = _qp.certify(cqp, w_full, z_full, ub_c / scale, q1)
                f_here = _qp.objective(cqp, w_full)
                Z_tail, u_tail = Z, u_plan
            lb = cert["lower"] * scale - (mu * budget if mu is not None else 0.0)
        else:
            cert = _qp.certify(qp, w, zd, J_ub / scale, q1)
            lb = cert["lower"] * scale
        t_cert = time.perf_counter() - t0
        if not math.isfinite(lb):
            raise OptimalControlError(
                "the lower bound could not be certified: the relaxation prices heat negatively at "
                f"{cert['n_deficit']} samples and Q1 = 0 gives no bound on the heat there"
            )
        # Every term of J is a quadratic form with a positive semidefinite weight (make_weights
        # checks Q, R, Q1, S_N, P_N), so J >= 0 for every input: 0 is a valid lower bound, and a
        # negative certificate (the dual's round-off around an optimum of 0, e.g. a zero reference
        # from rest) is raised to it rather than reported as a negative J*.
        # With the ageing term J >= Q_life · (a lower bound of Σ Δa_k), negative on the linear model.
        lb = max(lb, q_life * age_floor)
        budget_ok = budget is None or age_sim <= budget - 1e-12 * max(abs(budget), dt)
        gap = _gap(lb, J_ub) if budget_ok else math.inf
        if budget_ok and lb > J_ub + 1e-9 * max(1.0, abs(J_ub)):
            raise OptimalControlError(
                f"verification failed: the certified lower bound {lb!r} exceeds the simulated cost "
                f"{J_ub!r} of a feasible input sequence (a model mismatch between QP and env)"
            )
        stats = SolverStats(
            status=status, iterations=int(info.iterations), solve_time=float(info.solve_time),
            setup_time=t_build + t_setup, n_variables=qp.n_var, n_constraints=qp.n_eq + qp.n_in,
            n_equalities=qp.n_eq, nnz_kkt_factor=nnzL, primal_residual=float(info.res_primal),
            dual_residual=float(info.res_dual), duality_gap_rel=float(info.gap_rel),
            max_constraint_violation=viol, objective_check=obj_check,
            solver_dual_objective=(float(sol.obj_val_dual) + qp.const) * scale,
            certificate_deficit=cert["deficit"] * scale,
        )
        n_groups = grouping.n_groups if grouping is not None else 0
        per = int(grouping.per_sample().max()) if grouping is not None else 1
        rec = {
            "solve": it, "solver_rung": rung, "n_groups": n_groups, "max_groups_per_sample": per, "lower_bound": lb,
            "upper_bound": J_ub, "gap": gap, "qp_value": f_here * scale, "status": status,
            "iterations": int(info.iterations), "solve_time": float(info.solve_time),
            "setup_time": t_build + t_setup, "build_time": t_build, "simulate_time": t_sim,
            "certify_time": t_cert, "n_variables": qp.n_var, "n_constraints": qp.n_eq + qp.n_in,
            "nnz_kkt_factor": nnzL,
        }
        if tail is not None:
            rec["horizon"] = K
        if cuts is not None:
            rec["n_cuts"] = cuts.n
        if ageing_on:
            rec.update({"ageing_scale": qp.t_scale, "ageing": age_sim, "ageing_qp": _plan_ageing(d_qp, dt, weights.life_halving),
                        "life_budget_solved": budget_solve, "life_multiplier": mu})
        if it == 0:
            rec.update(presplit)
        history.append(rec)
        Zqp = np.hstack([X, d_qp[:, None]]) if tail is None else np.hstack([Z[:, :5], d_rel[:, None]])
        result = OptimalResult(
            lower_bound=lb, upper_bound=J_ub, gap=gap, u=u_plan, z=Z, z_qp=Zqp, qp_value=f_here * scale,
            thermal_model=model.thermal_model, panels=per if P_uniform is None else P_uniform,
            n_groups=n_groups, stats=stats, history=history, reference=r, z0=z0v, ageing=age_sim,
            life_budget=budget, life_multiplier=mu, horizon=K,
        )
        # Every solve's lower bound bounds the optimum (any grouping's relaxation is below the
        # model) and every plan that meets the budget bounds it from above: the result is the
        # best plan so far with the best bound so far.
        best_lb = max(best_lb, lb)
        if budget_ok and (best is None or J_ub < best.upper_bound):
            best = result
        if best is not None:
            if best_lb > best.upper_bound + 1e-9 * max(1.0, abs(best.upper_bound)):
                raise OptimalControlError(
                    f"verification failed: a certified lower bound {best_lb!r} exceeds the simulated cost "
                    f"{best.upper_bound!r} of a feasible input sequence (a model mismatch between QP and env)"
                )
            gap = _gap(best_lb, best.upper_bound)
            result = OptimalResult(**{**best.__dict__, "lower_bound": best_lb, "gap": gap, "stats": stats,
                                      "history": history})
        if polisher is not None and best is not None and gap > gap_tol and it >= POLISH_AFTER:
            # the reweighted tracker on the model's own nodes, continued from the best plan so far:
            # a plan of the model (no groups), whose simulated cost is another upper bound
            t0 = time.perf_counter()
            start = np.hstack([best.z[:N, :5], best.u[:, None]])
            u_p = np.clip(polisher.solve(r, z0v, 0, q_life=q_life, start=start).plan[:, 5], -u_max, u_max)
            Z_p = _qp.fast_states(model, u_p, z0v)
            J_p = _cost(cost_config, Z_p, u_p, r)
            rec.update({"polish_upper_bound": J_p, "polish_time": time.perf_counter() - t0})
            if J_p < best.upper_bound:
                if best_lb > J_p + 1e-9 * max(1.0, abs(J_p)):
                    raise OptimalControlError(
                        f"verification failed: a certified lower bound {best_lb!r} exceeds the simulated cost "
                        f"{J_p!r} of the polished plan (a model mismatch between QP and env)"
                    )
                best = OptimalResult(**{**best.__dict__, "upper_bound": J_p, "u": u_p, "z": Z_p,
                                        "ageing": _plan_ageing(Z_p, dt, weights.life_halving)})
                gap = _gap(best_lb, J_p)
                result = OptimalResult(**{**best.__dict__, "lower_bound": best_lb, "gap": gap, "stats": stats,
                                          "history": history})
        if gap <= gap_tol:
            break
        tightened = False
        if not abs_model:
            if budget is not None and not budget_ok:
                budget_solve = _tighten(budget, budget_solve, age_sim, dt)
                continue
            if ageing_on and rung + 1 < len(ladder):
                # the exponential cones' point is only as accurate as the solve: try the next rung
                rung += 1
                continue
            raise OptimalControlError(
                f"linear thermal model: the gap {gap:.3g} exceeds gap_tol={gap_tol:g} although the "
                f"QP is the model itself (solver status {status}, duality gap {info.gap_rel:.3g}); "
                "tighten solver_settings"
            )
        # ---- refine the grouping (or, with nothing left to refine, solve it more carefully)
        if P_uniform is not None:
            if P_uniform >= n_nodes:
                if rung + 1 == len(ladder):
                    break
                rung += 1
                continue
            P_uniform = min(n_nodes, 2 * P_uniform)
            grouping = _qp.uniform_grouping(K, n_nodes, P_uniform)
        else:
            dd_sim = np.diff(Z[: K + 1, 5])
            dd_qp = np.diff(d_qp)
            weight = q1 * np.abs(dd_sim + dd_qp) + 1e-300
            w_price = q_life
            if budget is not None:
                # the budget's multiplier, and at least the price at which the relaxation's error in
                # the ageing, relative to the budget, costs as much relative to the cost: a plan
                # can meet the budget only once the relaxation's ageing is near the model's
                w_price = max(mu or 0.0, max(abs(lb), abs(J_ub), 1e-12) / max(abs(budget), dt))
            if ageing_on and w_price > 0.0:
                weight = weight + _qp.ageing_price(Z[1:, 5], a4, w_price, dt, c_age)[:K]
            slack_budget = 0.1 * gap_tol * max(abs(lb), 1e-12)
            t0 = time.perf_counter()
            if use_cuts:
                new = grouping
                cuts, est, n_split = _qp.refine_cuts(grouping, cuts, X[:K], U, *quad, weight, slack_budget)
            else:
                new, est, n_split = _qp.refine_grouping(grouping, X[:K], U, *quad, weight, slack_budget)
            history[-1]["refine_time"] = time.perf_counter() - t0
            history[-1]["slack_estimate"] = est
            history[-1]["cuts_added" if use_cuts else "groups_split"] = n_split
            if budget is not None and (not budget_ok or budget_solve < budget):
                # the plan exceeds the budget (the relaxation's slack), or a tightened budget
                # leaves a gap: solve (on the refined grouping) for a budget corrected by the plan's
                # excess; while that excess is large the relaxation is far from the model and only
                # the grouping is refined (a budget tightened by it binds far too hard)
                far = n_split > 0 and age_sim - budget_solve > BUDGET_REFINE_FIRST * max(abs(budget), dt)
                new_b = budget_solve if far else _tighten(budget, budget_solve, age_sim, dt)
                tightened = new_b != budget_solve
                budget_solve = new_b
            if n_split == 0 and not tightened and tail is None:  # (a tail's prices move: solve again)
                if rung + 1 == len(ladder):
                    break
                rung += 1
                continue
            grouping = new
    assert result is not None
    if abs_model:
        # The upper bound exactly as the env accounts it: config.model.step, one step at a time.
        t0 = time.perf_counter()
        J_env, Z_env, _ = simulate_inputs(cost_config, result.u, r, z0v)
        history[-1]["simulate_env_time"] = time.perf_counter() - t0
        if abs(J_env - result.upper_bound) > 1e-9 * max(1.0, abs(J_env)):
            raise OptimalControlError(
                f"verification failed: the step-by-step simulation costs {J_env!r}, the batched one "
                f"{result.upper_bound!r}"
            )
        age_env = _plan_ageing(Z_env, dt, weights.life_halving)
        ok = budget is None or age_env <= budget
        result = OptimalResult(**{**result.__dict__, "upper_bound": J_env, "z": Z_env, "ageing": age_env,
                                  "gap": _gap(result.lower_bound, J_env) if ok else math.inf})
    total = time.perf_counter() - t_start
    result = OptimalResult(**{**result.__dict__, "total_time": total})
    if result.gap > gap_tol:
        last = history[-1]
        raise OptimalControlError(
            f"gap {result.gap:.3g} above gap_tol={gap_tol:g} after {len(history)} solve(s) "
            f"({last['n_groups']} node groups, up to {last['max_groups_per_sample']} per sample; "
            f"LB {result.lower_bound:.10g}, UB {result.upper_bound:.10g}"
            + (f"; the plan ages {result.ageing:.10g} s > life_budget={budget:g} s" if result.gap == math.inf
               and budget is not None else "")
            + "). The remaining gap is "
            + ("not from the grouping (nothing left to refine): heat lowers the cost somewhere, "
               "e.g. through the terminal term's sign" if len(history) < max_solves else
               "still closing: raise max_solves"),
            result=result,
        )
    return result
