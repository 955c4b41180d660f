"""LQG: the paper's LQ gains applied to a Kalman estimate (certainty equivalence).

Separation principle. For the linear Gaussian model of :mod:`controllers.estimation`, the
optimal output-feedback controller for a quadratic cost is the optimal state feedback of the
noise-free problem applied to the filtered estimate,

    u_k = −K_k ẑ_{k|k} + f_k,          ẑ_{k|k} = E[z_k | y_0 … y_k],

with ``K_k, f_k`` from any :class:`controllers.exact.LQDesign` (exact LQR/LQT, steady-state,
classical, paper) or a constant gain. With the steady-state filter and a constant gain the
closed loop on ``[z_k; ẑ_{k|k−1}]`` has the eigenvalues of ``A − B K`` together with those of
``A − L C`` (``L = A M`` the predictor gain).

Expected cost (:func:`lqg_regulator_cost`). With ``S, K`` the stabilising DARE solution and gain
of the regulator ``ℓ(z, u) = zᵀQz z + 2 zᵀNzu u + uᵀRu u`` (:func:`controllers.problem.augmented_lq`,
reference zero), ``M_u = Ru + BᵀSB`` and the identity
``ℓ(z, u) + (Az + Bu)ᵀS(Az + Bu) − zᵀSz = (u + Kz)ᵀ M_u (u + Kz)``, the controller
``u_k = −K ẑ_{k|k}`` gives ``u_k + K z_k = K ẽ_k`` (``ẽ_k = z_k − ẑ_{k|k}``), hence exactly, for
any horizon ``N``::

    E[Σ_{k<N} U_k + z_Nᵀ S z_N] = z̄_0ᵀ S z̄_0 + tr(S P_0)                 (initial state)
                               + N tr(S W)                             (process noise)
                               + Σ_{k<N} tr(Kᵀ M_u K P_{k|k})           (estimation error)
                               + N tr(Q1 W_dd)                         (realised Δd)

where ``z_0 ~ N(z̄_0, P_0)``, ``P_{k|k}`` is the filter's error covariance, and the last term
is there because the environment's utility weighs the realised ``Δd_k = d_{k+1} − d_k``, which
contains the noise ``B2 w_k + w_{d,k}`` (variance ``W_dd = W[5, 5]``). The first three terms
without the estimation term are the full-state LQ cost under the same noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ema_env.cost import CostWeights
from ema_env.model import EMAModel

from .dare import solve_dare
from .estimation import Estimator, KalmanFilter
from .exact import LQDesign
from .observation import KalmanLoop
from .problem import augmented_lq

__all__ = ["LQGController", "LQGCost", "lqg_regulator_cost", "regulator_gain"]


class LQGController:
    """Certainty-equivalent controller ``u_k = −K_k ẑ_{k|k} + f_k`` (module docstring).

    Args:
        control (LQDesign or array_like (m, 6) or (1, m, 6)): The state feedback: a design
            (time-varying ``K`` (N, m, 6) and feed-forward ``f`` (N, m)) or a constant gain ``K``.
        estimator (Estimator): e.g. :class:`controllers.estimation.KalmanFilter`; its ``update``
            must return ``ẑ_{k|k}``.
        f (array_like (N, m), optional): Feed-forward for a constant gain (default zero,
            unlimited horizon).

    Usage (one call per sample; rows are episodes)::

        ctrl.reset(z0_mean, n_rows)
        for k in range(N):
            u = ctrl.act(y_k)          # predict(u_{k−1}), update(y_k), u_k = −K_k ẑ_{k|k} + f_k
            u_applied = clip(u)        # optional: then ctrl.applied(u_applied)
            ...

    ``act`` feeds the previous input to ``estimator.predict`` before the update; by default
    that is the input it returned, :meth:`applied` replaces it by the one really applied. The
    estimate and the time update are those of the certainty-equivalent loop
    :class:`controllers.observation.KalmanLoop` (the inputs in the plant's units, not clipped).

    Raises:
        ValueError: A gain of the wrong shape, or ``f`` with a design.
    """

    def __init__(self, control: LQDesign | Any, estimator: Estimator, f: Any = None) -> None:
        if isinstance(control, LQDesign):
            if f is not None:
                raise ValueError("f is taken from the LQDesign; pass f only with a constant gain")
            K, ff = np.asarray(control.K, dtype=np.float64), np.asarray(control.f, dtype=np.float64)
        else:
            K = np.array(control, dtype=np.float64)
            if K.ndim == 2:
                K = K[None]
            if K.ndim != 3 or K.shape[0] != 1 or K.shape[2] != 6 or not np.all(np.isfinite(K)):
                raise ValueError(f"a constant gain K must be a finite (m, 6) array, got shape {np.shape(control)}")
            if f is None:
                ff = None
            else:
                ff = np.array(f, dtype=np.float64).reshape(-1, K.shape[1])
                if not np.all(np.isfinite(ff)):
                    raise ValueError("f must be finite")
        self.loop = KalmanLoop(estimator)
        self.K = K
        self.f = ff
        self.m = K.shape[1]
        self.estimator = estimator
        self.k = 0
        self._pending: np.ndarray | None = None
        self._started = False

    @property
    def N(self) -> int | None:
        """Horizon of the design (``None``: constant gain without feed-forward, unlimited)."""
        if self.f is not None:
            return self.f.shape[0]
        return None if self.K.shape[0] == 1 else self.K.shape[0]

    def reset(self, z0_mean: Any = None, n_rows: int | None = None) -> None:
        """Start an episode per row at ``k = 0`` (``estimator.reset(z0_mean, n_rows)``)."""
        self.loop.start(n_rows, z0_mean)
        self.k = 0
        self._pending = None
        self._started = True

    def act(self, y: Any) -> np.ndarray:
        """Input ``u_k`` for measurements ``y_k``: (n_rows, m), or (m,) for a 1-D ``y``.

        Raises:
            RuntimeError: Before :meth:`reset`, or past the design's horizon.
        """
        if not self._started:
            raise RuntimeError("call reset(z0_mean, n_rows) before act()")
        N = self.N
        if N is not None and self.k >= N:
            raise RuntimeError(f"the design covers N = {N} samples; step {self.k} is past it")
        if self._pending is not None:
            self.loop.time_update(self._pending[:, 0] if self.m == 1 else self._pending)
        zhat = self.loop.measure(y)
        one = zhat.ndim == 1
        Z = zhat[None] if one else zhat
        Kk = self.K[0 if self.K.shape[0] == 1 else self.k]
        u = -(Z @ Kk.T)
        if self.f is not None:
            u = u + self.f[self.k]
        self._pending = u
        self.k += 1
        return u[0].copy() if one else u.copy()

    def applied(self, u: Any) -> None:
        """Tell the estimator which input was really applied at the last :meth:`act` (e.g. clipped)."""
        if self._pending is None:
            raise RuntimeError("applied() must follow act()")
        U = np.array(u, dtype=np.float64).reshape(self._pending.shape)
        if not np.all(np.isfinite(U)):
            raise ValueError("u must be finite")
        self._pending = U

    @property
    def estimate(self) -> np.ndarray:
        """The estimator's current estimate (``ẑ_{k|k}`` right after :meth:`act`)."""
        return self.estimator.estimate


def regulator_gain(model: EMAModel, weights: CostWeights) -> tuple[np.ndarray, np.ndarray]:
    """``(S, K)``: verified stabilising DARE solution and gain of the infinite-horizon regulator
    ``ℓ(z, u)`` of :func:`controllers.problem.augmented_lq` (reference zero); ``u = −K z``."""
    lq = augmented_lq(model, weights)
    return solve_dare(lq.A, lq.B, lq.Qz, lq.Ru, lq.Nzu)


@dataclass(frozen=True)
class LQGCost:
    """Terms of the expected LQG cost (:func:`lqg_regulator_cost`)."""

    initial: float  # z̄_0ᵀ S z̄_0 + tr(S P_0)
    process: float  # N tr(S W)
    estimation: float  # Σ_k tr(Kᵀ M_u K P_{k|k})
    realised_delta_d: float  # N tr(Q1 W_dd)

    @property
    def total(self) -> float:
        return self.initial + self.process + self.estimation + self.realised_delta_d

    @property
    def full_state(self) -> float:
        """Expected cost of the full-state LQ ``u = −K z`` under the same noise."""
        return self.total - self.estimation


def lqg_regulator_cost(
    model: EMAModel, weights: CostWeights, estimator: KalmanFilter, N: int, z0_mean: Any = None,
) -> LQGCost:
    """Expected cost of the LQG regulator ``u_k = −K ẑ_{k|k}`` over ``N`` samples (module doc).

    ``E[Σ_{k<N} U_k + z_Nᵀ S z_N]`` with ``U_k`` the environment's utility (reference zero,
    realised ``Δd``), ``S, K`` from :func:`regulator_gain`, ``z_0 ~ N(z0_mean, estimator.P0)``
    and the filter's prior ``ẑ_{0|−1} = z0_mean``; exact for the linear thermal model.

    Args:
        model (EMAModel): The plant.
        weights (CostWeights): The cost (``task`` "regulate" or "track" with r = 0).
        estimator (KalmanFilter): Supplies ``W``, ``P0`` and ``P_{k|k}``
            (:meth:`KalmanFilter.covariance_sequence`).
        N (int): Horizon.
        z0_mean (array_like (6,), optional): Mean of ``z_0`` (default zeros).

    Returns:
        LQGCost: The terms of the expected cost.
    """
    S, K = regulator_gain(model, weights)
    lq = augmented_lq(model, weights)
    z0 = np.zeros(6) if z0_mean is None else np.asarray(z0_mean, dtype=np.float64).reshape(6)
    seq = estimator.covariance_sequence(N)
    Mu = lq.Ru + lq.B.T @ S @ lq.B
    KMK = K.T @ Mu @ K
    W = estimator.W
    return LQGCost(
        initial=float(z0 @ S @ z0 + np.trace(S @ estimator.P0)),
        process=float(N * np.trace(S @ W)),
        estimation=float(np.einsum("ij,kji->", KMK, seq.P_post)),
        realised_delta_d=float(N * weights.Q1[0, 0] * W[5, 5]),
    )
