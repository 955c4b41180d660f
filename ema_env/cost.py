"""The paper's cost: the stage utility (4)/(25) and its terminal term, shared by every consumer.

Tracking task (eq. (25), docs/model.md §2), with ``Δd_k = d_{k+1} − d_k`` as it happens in the step:

    U_k = (C1 x_k − r_k)ᵀ Q (C1 x_k − r_k) + u_kᵀ R u_k + Δd_kᵀ Q1 Δd_k  [+ Q_life Δa_k]
    Φ_N = (C1 x_N − r_N)ᵀ S̄_N (C1 x_N − r_N) + Δd_Nᵀ P̄_N Δd_N,   Δd_N = A3 x_N + (A4 − I) d_N

Regulator task (eqs. (4), (6)): the first term is ``x_kᵀ Q x_k`` (``Q`` 5×5) and ``x_Nᵀ S̄_N x_N``.

Insulation ageing (docs/model.md §2): with ``Q_life > 0`` the stage utility gains
``Q_life · Δa_k``, ``Δa_k = dt · (2^{d_{k+1}/h} − 1)`` the step's ageing beyond ambient in seconds
at ambient (:func:`ema_env.insulation.ageing_increment`, ``h = life_halving``). The terminal cost
``Φ_N`` has no ageing term: the ageing of the episode is that of its ``N`` steps. With the default
``Q_life = 0`` the term is not added at all, so ``U_k`` is the paper's to the bit.

The paper's ``½`` factors scale ``J`` only; here ``J = Σ_k U_k + Φ_N`` without ``½``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .insulation import DEFAULT_HALVING, ageing_increment
from .validate import choice, non_negative_real, not_text, positive_real, weight_bound

__all__ = ["CostWeights", "make_weights", "stage_utility", "terminal_cost", "TASKS"]

TASKS = ("track", "regulate")


def _as_weight(name: str, value: Any, dim: int, *, positive_definite: bool) -> np.ndarray:
    """A symmetric PSD (or PD) weight of size ``dim``: scalar → ``value·I``, vector → diagonal."""
    if isinstance(value, (bool, np.bool_)) or np.iscomplexobj(value):
        raise ValueError(f"{name} must be a real number or a {dim}x{dim} real matrix, got {value!r}")
    not_text(name, value, f"a number or a {dim}x{dim} matrix of numbers")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a number or a {dim}x{dim} matrix, got {value!r}"
        ) from None
    if arr.ndim == 0:
        arr = arr * np.eye(dim)
    elif arr.shape == (dim,):
        arr = np.diag(arr)
    elif arr.shape != (dim, dim):
        raise ValueError(
            f"{name} must be a scalar, a length-{dim} diagonal or a {dim}x{dim} matrix, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    weight_bound(name, arr, value)
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    scale = max(1.0, float(np.max(np.abs(eig))))
    if positive_definite and eig.min() <= 0.0:
        raise ValueError(f"{name} must be positive definite (> 0), got eigenvalues {eig.tolist()}")
    if eig.min() < -1e-12 * scale:
        raise ValueError(
            f"{name} must be positive semidefinite (>= 0), got eigenvalues {eig.tolist()}"
        )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CostWeights:
    """Validated weights of the utility. Shapes: ``Q``, ``S_N``: (p, p) with p = 1 for
    ``task="track"`` (output error) or (5, 5) for ``task="regulate"``; ``R``: (1, 1);
    ``Q1``, ``P_N``: (1, 1). ``Q_life`` (≥ 0, 1/s) weighs the ageing ``Δa_k`` (s at ambient);
    ``life_halving`` is Montsinger's ``h`` (K)."""

    task: str
    Q: np.ndarray
    R: np.ndarray
    Q1: np.ndarray
    S_N: np.ndarray
    P_N: np.ndarray
    Q_life: float = 0.0
    life_halving: float = DEFAULT_HALVING

    def __post_init__(self) -> None:
        # Scalar copies for the hot path of stage_utility (1x1 weights are plain floats).
        object.__setattr__(self, "_q", float(self.Q[0, 0]) if self.Q.shape == (1, 1) else None)
        object.__setattr__(self, "_r", float(self.R[0, 0]))
        object.__setattr__(self, "_q1", float(self.Q1[0, 0]))

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form (``Q_life`` and ``life_halving`` only when ``Q_life > 0``: without
        the ageing term the halving does not enter the cost, and the weights of the paper's cost
        keep the form they had before the term existed, e.g. in the keys of the shipped optima)."""
        out = {
            "task": self.task,
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "Q1": self.Q1.tolist(),
            "S_N": self.S_N.tolist(),
            "P_N": self.P_N.tolist(),
        }
        if self.Q_life > 0.0:
            out["Q_life"] = float(self.Q_life)
            out["life_halving"] = float(self.life_halving)
        return out


def make_weights(
    task: str = "track",
    Q: Any = 4000.0,
    R: Any = 1.0,
    Q1: Any = 1e8,
    S_N: Any = None,
    P_N: Any = None,
    Q_life: Any = 0.0,
    life_halving: Any = DEFAULT_HALVING,
) -> CostWeights:
    """Validate the weights of docs/model.md §2 (defaults: the paper's ``Q = 4000``, ``R = 1``,
    ``Q1 = 1e8``, ``S̄_N = Q``, ``P̄_N = Q1``; no ageing term, ``Q_life = 0``, and Montsinger's
    ``life_halving = 10`` K).

    Raises:
        ValueError: unknown ``task``; a weight that is not finite, not symmetric, has the wrong
            shape, is negative (``Q, Q1, S_N, P_N, Q_life`` must be ≥ 0) or not positive (``R > 0``), has
            an entry above :data:`ema_env.validate.MAX_WEIGHT` (1e12) or is given as a string;
            ``life_halving`` not in ``[MIN_HALVING, MAX_HALVING]`` K.
    """
    choice("task", task, TASKS)
    p = 1 if task == "track" else 5
    Qm = _as_weight("Q", Q, p, positive_definite=False)
    Rm = _as_weight("R", R, 1, positive_definite=True)
    Q1m = _as_weight("Q1", Q1, 1, positive_definite=False)
    Sm = Qm if S_N is None else _as_weight("S_N", S_N, p, positive_definite=False)
    Pm = Q1m if P_N is None else _as_weight("P_N", P_N, 1, positive_definite=False)
    q_life = non_negative_real("Q_life", Q_life)
    weight_bound("Q_life", np.array([q_life]), Q_life)
    h = positive_real("life_halving", life_halving, "K")
    if not MIN_HALVING <= h <= MAX_HALVING:
        raise ValueError(f"life_halving must be in [{MIN_HALVING:g}, {MAX_HALVING:g}] K, got {life_halving!r}")
    return CostWeights(task, Qm, Rm, Q1m, Sm, Pm, q_life, h)


#: Accepted range of ``life_halving`` (K). Montsinger's 10 K is the common value; measured
#: insulation systems halve their life every 6-15 K. Below 1 K the ageing of a winding at the
#: failure temperature (100 K) would be 2^100 times that at ambient.
MIN_HALVING, MAX_HALVING = 1.0, 1000.0


def _error_term(W: np.ndarray, e: np.ndarray) -> np.ndarray:
    if W.shape == (1, 1):
        return W[0, 0] * e * e
    return np.einsum("...i,ij,...j->...", e, W, e)


def stage_utility(
    weights: CostWeights,
    model: Any,
    z: np.ndarray,
    u: Any,
    r: Any,
    z_next: np.ndarray,
    Q1: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``U_k`` and its terms for state(s) ``z`` (…, 6), input(s) ``u`` (…), reference(s) ``r``
    (…; ignored by ``task="regulate"``) and the next state(s) ``z_next`` (…, 6). ``model``
    supplies the tracked output ``C1 x = x[model.output_index]`` and ``dt``. ``Q1`` (scalar or (…,))
    replaces the weights' ``Q1`` (an episode's own, drawn with ``q1_range``).

    ``U = ((tracking + input) + degradation) + Q_life · ageing`` in this order (the last term only
    when ``Q_life > 0``).

    Returns:
        ``(U, tracking_cost, input_cost, degradation_cost, delta_d, ageing)``, each of shape
        ``z.shape[:-1]``; ``ageing`` is ``Δa_k`` (s at ambient), whatever ``Q_life``.
    """
    if weights.task == "track":
        e = z[..., model.output_index] - r
        err = weights._q * e * e
    else:
        err = _error_term(weights.Q, z[..., :5])
    inp = weights._r * u * u
    dd = z_next[..., 5] - z[..., 5]
    deg = (weights._q1 if Q1 is None else Q1) * dd * dd
    age = ageing_increment(z_next[..., 5], model.dt, weights.life_halving)
    if type(err) is np.ndarray:  # batched: sum in place
        U = err + inp
        U += deg
        if weights.Q_life > 0.0:
            U += weights.Q_life * age
        return U, err, inp, deg, dd, age
    U = err + inp + deg
    if weights.Q_life > 0.0:
        U = U + weights.Q_life * age
    return U, err, inp, deg, dd, age


def terminal_cost(
    weights: CostWeights, model: Any, z_N: np.ndarray, r_N: Any, P_N: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``Φ_N`` of docs/model.md §2 and its terms, for final state(s) ``z_N`` (…, 6) and final
    reference(s) ``r_N``: ``Φ_N = (C1 x_N − r_N)ᵀ S̄_N (C1 x_N − r_N) + Δd_Nᵀ P̄_N Δd_N`` with
    ``Δd_N = A3 x_N + (A4 − I) d_N`` (regulator: ``x_Nᵀ S̄_N x_N`` for the first term).

    ``P_N`` (scalar or (…,)) replaces the weights' ``P̄_N`` (an episode's own ``Q1``).

    Returns:
        ``(Φ_N, tracking_term, degradation_term, Δd_N)``, each of shape ``z_N.shape[:-1]``, as
        :func:`stage_utility` returns ``U_k`` with its terms.
    """
    if weights.task == "track":
        err = _error_term(weights.S_N, z_N[..., model.output_index] - r_N)
    else:
        err = _error_term(weights.S_N, z_N[..., :5])
    dd = model.terminal_delta_d(z_N)
    deg = (weights.P_N[0, 0] if P_N is None else P_N) * dd * dd
    return err + deg, err, deg, dd
