"""State estimation for the EMA: sensors, noise, detectability and batched Kalman filters.

The paper (§4) assumes every state and the winding temperature ``d`` measured. A real
actuator measures the motor current and the load position, perhaps the winding temperature,
not the speeds, and every sensor is noisy. This module provides the estimator of an LQG
(certainty-equivalent) controller, :mod:`controllers.lqg`.

Stochastic model (the linear augmented system of :class:`ema_env.model.EMAModel`)::

    z_{k+1} = A z_k + B (u_k + w_k) + e_d w_{d,k},    w_k ~ N(0, σ_w²),  w_{d,k} ~ N(0, σ_d²)
    y_k     = C z_k + v_k,                            v_k ~ N(0, V),     V = diag(σ_i²)

with ``z = [i_m, θ_m, ω_m, θ_l, ω_l, d]``, the process noise entering at the plant input (the
motor-position command, rad) and, optionally, directly on ``d`` (``e_d = [0 0 0 0 0 1]ᵀ``), so
``W = Cov(process) = σ_w² B Bᵀ + σ_d² e_d e_dᵀ``. ``C`` (p × 6) selects the measured
components of ``z`` (:func:`output_matrix`).

Kalman filter (time update / measurement update), shared covariance for all rows::

    predict:  ẑ_{k+1|k} = A ẑ_{k|k} + B u_k                 P_{k+1|k} = A P_{k|k} Aᵀ + W
    update:   e_k = y_k − C ẑ_{k|k−1}                         S_k = C P_{k|k−1} Cᵀ + V
              M_k = P_{k|k−1} Cᵀ S_k⁻¹                        (filter gain, 6 × p)
              ẑ_{k|k} = ẑ_{k|k−1} + M_k e_k                  P_{k|k} = (I − M_k C) P_{k|k−1} (I − M_k C)ᵀ + M_k V M_kᵀ

The covariance update is Joseph's form, valid for any gain ``M_k``, so ``P`` is the true error
covariance of the estimator actually run (also with the fixed steady-state gain started from
any ``P0``, and with the plant-only structure below). For ``thermal_model="abs"`` the mean is
propagated through the model's own step (``d`` by its quadrature on the estimate) and ``P``,
``M_k`` come from the linear augmented model: a linearised filter, consistent only
approximately there.

Steady-state filter. ``P = P_∞`` (a-priori) solves the DARE of the dual problem,

    P = A P Aᵀ − A P Cᵀ (C P Cᵀ + V)⁻¹ C P Aᵀ + W,

obtained with the project's verified :func:`controllers.dare.solve_dare` on
``(Aᵀ, Cᵀ, W, V)`` (outputs whitened first, ``C → Lv⁻¹C``, ``V → I``; the same ``P``). The dual
gain ``K_dual = (V + C P Cᵀ)⁻¹ C P Aᵀ = Lᵀ`` is the *predictor* gain ``L = A M_∞`` (what
``control.dlqe`` returns); ``M_∞ = P Cᵀ (C P Cᵀ + V)⁻¹`` is the *filter* gain;
``ρ(A − L C) < 1`` is checked.

Convention. The paper's control ``u_k`` depends on ``z_k``; the certainty-equivalent controller
uses the *filtered* estimate ``ẑ_{k|k} = E[z_k | y_0 … y_k]`` (:meth:`KalmanFilter.update`
returns it) and, after applying ``u_k``, calls :meth:`KalmanFilter.predict` to form
``ẑ_{k+1|k}``.

Detectability. ``y`` does not depend on ``d`` unless ``"d"`` is measured (``A2 = 0``: the
temperature does not feed back into the plant), and with the paper's ``T0 = +1e-3`` the ``d``
mode is unstable, ``λ = e^{T0·Ts} ≈ 1 + 1e-5`` per sample. So with ``y = [i_m, θ_l]`` (paper
§4.1) the augmented pair ``(A, C)`` is not detectable (PBH: ``rank [A − λI; C] < 6`` at that
``|λ| ≥ 1``; :func:`undetectable_modes`) and no filter of ``z`` has a stabilising Riccati
solution: :class:`NotDetectableError`. Two ways out:

* ``structure="augmented"`` (default when ``"d"`` is measured): the Kalman filter of the
  6-state augmented system. Steady state needs ``(A, C)`` detectable; the time-varying filter
  exists for any sensor set (its ``d`` variance then grows without bound).
* ``structure="plant"`` (default without a temperature sensor): the Kalman filter of the five
  plant states (``A1, B1`` and ``C`` on ``x``; always detectable here, ``A1`` is Schur), and
  ``d`` propagated open loop from the estimated current,
  ``d̂_{k+1} = A4 d̂_k + A3 x̂_{k|k} + B2 u_k`` ("linear"; "abs": the model's quadrature on
  ``x̂_{k|k}``). The d-row of the gain is zero; ``P`` (through Joseph's form) reports the drift,
  the growing variance of ``d − d̂``: ``drift_std = sqrt(P[5, 5])``.

Default noise levels: the sensors' in :mod:`ema_env.sensors` (:data:`DEFAULT_SENSOR_STD`, where
each value is justified), the process noise of :class:`NoiseModel` here; the paper gives none,
these are order-of-magnitude values, to be replaced by a data sheet:

==========  ============  =======================================================================
noise       σ             why
==========  ============  =======================================================================
w (input)   0.01 rad      lumped unmodelled disturbance (load torque, friction, cogging, command
                          quantisation) as an equivalent input; a modelling choice
w_d (on d)  1e-4 K        per sample: a random walk of 1e-3 K/√s (ambient changes, error of the
                          thermal coefficients R0, T0)
==========  ============  =======================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.linalg

from ema_env.model import EMAModel
from ema_env.sensors import (
    DEFAULT_SENSOR_STD,
    DEFAULT_SENSORS,
    ENCODER_COUNTS,
    SENSOR_NAMES,
    SENSOR_UNITS,
    check_sensors,
    output_matrix,
    sensor_std,
)

from .dare import solve_dare

__all__ = [
    "SENSOR_NAMES",
    "SENSOR_UNITS",
    "DEFAULT_SENSORS",
    "DEFAULT_SENSOR_STD",
    "ENCODER_COUNTS",
    "KINDS",
    "STRUCTURES",
    "NotDetectableError",
    "output_matrix",
    "SensorModel",
    "NoiseModel",
    "undetectable_modes",
    "is_detectable",
    "SteadyStateKalman",
    "steady_state_kalman",
    "CovarianceSequence",
    "Estimator",
    "KalmanFilter",
    "EXACT_SENSOR_STD",
    "initial_state_prior",
    "kalman_filter_for",
]

KINDS: tuple[str, ...] = ("steady", "time_varying")
STRUCTURES: tuple[str, ...] = ("auto", "augmented", "plant")


class NotDetectableError(ValueError):
    """The requested estimator cannot exist: an unstable mode is invisible to the sensors.

    Attributes:
        sensors (tuple of str or None): The sensor set (when known).
        modes (list of complex): The eigenvalues with ``|λ| ≥ 1`` that fail the PBH test
            ``rank [A − λI; C] = n``.
    """

    def __init__(self, message: str, sensors: Sequence[str] | None = None, modes: Sequence[complex] = ()):
        super().__init__(message)
        self.sensors = None if sensors is None else tuple(sensors)
        self.modes = list(modes)


# ---------------------------------------------------------------------------- sensors and noise
def _positive(name: str, value: Any, *, allow_zero: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        need = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {need}, got {value!r}")
    return v


@dataclass(frozen=True)
class SensorModel:
    """Which components of ``z`` are measured, and their Gaussian noise: ``y = C z + v``.

    Args:
        sensors (sequence of str): Names from :data:`SENSOR_NAMES`; default :data:`DEFAULT_SENSORS`.
        std (mapping name → σ, sequence of σ (one per sensor) or None): Measurement-noise
            standard deviations in the sensors' units (:data:`SENSOR_UNITS`); missing names take
            :data:`DEFAULT_SENSOR_STD`. Every σ must be finite and > 0 (``V`` must be invertible).

    Attributes:
        C (ndarray (p, 6)): Output matrix (:func:`output_matrix`).
        V (ndarray (p, p)): ``diag(σ²)``.
        p (int): Number of measured outputs.

    Raises:
        ValueError: Bad sensor names (see :func:`output_matrix`), a σ for a sensor not in
            ``sensors``, a σ sequence of the wrong length, or a σ that is not finite and positive.
    """

    sensors: tuple[str, ...] = DEFAULT_SENSORS
    std: Any = None

    def __post_init__(self) -> None:
        names = check_sensors(self.sensors)
        stds = sensor_std(names, self.std, allow_zero=False)
        object.__setattr__(self, "sensors", names)
        object.__setattr__(self, "std", stds)
        C = output_matrix(names)
        V = np.diag(np.square(stds))
        for a in (C, V):
            a.setflags(write=False)
        object.__setattr__(self, "_C", C)
        object.__setattr__(self, "_V", V)

    @property
    def C(self) -> np.ndarray:
        return self._C

    @property
    def V(self) -> np.ndarray:
        return self._V

    @property
    def p(self) -> int:
        return len(self.sensors)

    @property
    def measures_d(self) -> bool:
        return "d" in self.sensors

    def measure(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy measurements ``y = C z + v`` for state(s) ``z`` (..., 6) → (..., p)."""
        z = np.asarray(z, dtype=np.float64)
        if z.shape[-1:] != (6,):
            raise ValueError(f"z must have shape (..., 6), got {z.shape}")
        y = z @ self._C.T
        return y + rng.standard_normal(y.shape) * np.asarray(self.std)


@dataclass(frozen=True)
class NoiseModel:
    """Process noise: ``σ_w`` (rad) at the plant input and ``σ_d`` (K per sample) on ``d``.

    ``z_{k+1} = A z_k + B (u_k + w_k) + e_d w_{d,k}``, so ``W = G Qw Gᵀ = σ_w² B Bᵀ + σ_d² e_d e_dᵀ``
    with the noise input ``G = [B, e_d]`` (6 × 2) and ``Qw = diag(σ_w², σ_d²)``.

    Args:
        sigma_w (float, default 1e-2): Standard deviation of the input disturbance per sample
            (rad), >= 0.
        sigma_d (float, default 1e-4): Standard deviation of the direct disturbance of ``d`` per
            sample (K), >= 0.

    Raises:
        ValueError: Negative or non-finite values.
    """

    sigma_w: float = 1e-2
    sigma_d: float = 1e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_w", _positive("sigma_w", self.sigma_w, allow_zero=True))
        object.__setattr__(self, "sigma_d", _positive("sigma_d", self.sigma_d, allow_zero=True))

    def G(self, model: EMAModel) -> np.ndarray:
        """Noise input matrix ``[B, e_d]`` (6 × 2)."""
        G = np.zeros((6, 2))
        G[:, 0] = model.B[:, 0]
        G[5, 1] = 1.0
        return G

    @property
    def Qw(self) -> np.ndarray:
        """``diag(σ_w², σ_d²)`` (2 × 2)."""
        return np.diag([self.sigma_w**2, self.sigma_d**2])

    def W(self, model: EMAModel) -> np.ndarray:
        """Process-noise covariance ``σ_w² B Bᵀ + σ_d² e_d e_dᵀ`` (6 × 6) on ``z``."""
        G = self.G(model)
        W = G @ self.Qw @ G.T
        return 0.5 * (W + W.T)


# ---------------------------------------------------------------------------- detectability
def undetectable_modes(A: Any, C: Any, tol: float = 1e-10) -> list[complex]:
    """Eigenvalues of ``A`` with ``|λ| ≥ 1`` that are unobservable from ``y = C z`` (PBH test).

    A mode fails when the smallest singular value of ``[A − λI; C]`` is at most
    ``tol · max(1, σ_max)``. ``(A, C)`` is detectable iff the list is empty.

    Args:
        A (array_like (n, n)): The state matrix.
        C (array_like (p, n)): The output matrix.
        tol (float): Relative rank tolerance.

    Returns:
        list of complex: The undetectable eigenvalues (empty iff ``(A, C)`` is detectable).
    """
    A = np.asarray(A, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64)
    n = A.shape[0]
    if A.shape != (n, n) or C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"A must be square and C have {n} columns, got shapes {A.shape}, {C.shape}")
    bad = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0:
            sv = np.linalg.svd(np.vstack([A - lam * np.eye(n), C]), compute_uv=False)
            if sv[-1] <= tol * max(1.0, sv[0]):
                bad.append(complex(lam))
    return bad


def is_detectable(A: Any, C: Any, tol: float = 1e-10) -> bool:
    """``True`` iff every mode with ``|λ| ≥ 1`` passes the PBH test (:func:`undetectable_modes`)."""
    return not undetectable_modes(A, C, tol)


# ---------------------------------------------------------------------------- steady state
@dataclass(frozen=True, eq=False)
class SteadyStateKalman:
    """Steady-state Kalman filter of ``(A, C, W, V)`` (all float64).

    Attributes:
        P_prior (ndarray (n, n)): A-priori covariance ``P_∞ = P_{k|k−1}``, the dual DARE's
            solution (``control.dlqe``'s ``P``).
        P_post (ndarray (n, n)): A-posteriori covariance ``P_{k|k} = (I − M C) P_∞``.
        M (ndarray (n, p)): Filter gain ``P_∞ Cᵀ S⁻¹`` (``ẑ_{k|k} = ẑ_{k|k−1} + M e_k``).
        L (ndarray (n, p)): Predictor gain ``A M`` (``control.dlqe``'s ``L``).
        S (ndarray (p, p)): Innovation covariance ``C P_∞ Cᵀ + V``.
        spectral_radius (float): ``ρ(A − L C) = ρ(A (I − M C)) < 1``.
    """

    P_prior: np.ndarray
    P_post: np.ndarray
    M: np.ndarray
    L: np.ndarray
    S: np.ndarray
    spectral_radius: float


def steady_state_kalman(A: Any, C: Any, W: Any, V: Any, sensors: Sequence[str] | None = None) -> SteadyStateKalman:
    """Steady-state Kalman filter from the verified DARE of the dual problem.

    Solves ``P = A P Aᵀ − A P Cᵀ (C P Cᵀ + V)⁻¹ C P Aᵀ + W`` with
    ``solve_dare(Aᵀ, C̃ᵀ, W, I)`` on the whitened outputs ``C̃ = Lv⁻¹ C``, ``V = Lv Lvᵀ`` (the same
    equation; better conditioned for small ``V``; residual and ``ρ(A − L C) < 1`` checked), then
    ``S = C P Cᵀ + V``, ``M = P Cᵀ S⁻¹``, ``L = A M``, ``P_post = (I − M C) P``.

    Args:
        A (array_like (n, n)): The state matrix.
        C (array_like (p, n)): The output matrix.
        W (array_like (n, n)): PSD process-noise covariance.
        V (array_like (p, p)): PD measurement-noise covariance.
        sensors (sequence of str, optional): Names for the error message only.

    Returns:
        SteadyStateKalman: The stationary covariances and gains.

    Raises:
        NotDetectableError: ``(A, C)`` is not detectable (the modes are listed).
        controllers.dare.DAREError: Detectable, but no accurate stabilising solution (e.g. a mode
            on the unit circle not excited by ``W``).
    """
    A = np.asarray(A, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64)
    bad = undetectable_modes(A, C)
    if bad:
        which = f" sensors {list(sensors)}" if sensors is not None else " outputs C"
        modes = [complex(round(z.real, 12), round(z.imag, 12)) for z in bad]
        raise NotDetectableError(
            f"no steady-state Kalman filter exists: (A, C) is not detectable with the{which}; "
            f"mode(s) with |λ| >= 1 unobservable from y: {modes}",
            sensors, bad,
        )
    V = np.asarray(V, dtype=np.float64)
    # Whitened outputs ỹ = Lv⁻¹ y (V = Lv Lvᵀ): the same P, with the dual DARE's R = I. An exact
    # change of coordinates that keeps the solver accurate when V is tiny (a nearly perfect sensor).
    Lv = np.linalg.cholesky(0.5 * (V + V.T))
    Cw = scipy.linalg.solve_triangular(Lv, C, lower=True)
    P, _ = solve_dare(A.T, Cw.T, W, np.eye(C.shape[0]))
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + V
    S = 0.5 * (S + S.T)
    M = np.linalg.solve(S, C @ P).T
    L = A @ M
    I_MC = np.eye(A.shape[0]) - M @ C
    P_post = I_MC @ P @ I_MC.T + M @ V @ M.T
    P_post = 0.5 * (P_post + P_post.T)
    rho = float(np.max(np.abs(np.linalg.eigvals(A - L @ C))))
    return SteadyStateKalman(P_prior=P, P_post=P_post, M=M, L=L, S=S, spectral_radius=rho)


@dataclass(frozen=True, eq=False)
class CovarianceSequence:
    """Covariances and gains of a filter over ``N`` samples from ``P0`` (float64).

    ``P_prior[k] = P_{k|k−1}``, ``P_post[k] = P_{k|k}``, ``M[k]`` the gain used at ``k``,
    ``S[k] = C P_{k|k−1} Cᵀ + V``; shapes (N, 6, 6), (N, 6, 6), (N, 6, p), (N, p, p).
    """

    P_prior: np.ndarray
    P_post: np.ndarray
    M: np.ndarray
    S: np.ndarray

    @property
    def drift_std(self) -> np.ndarray:
        """``sqrt(P_{k|k}[5, 5])`` (N,): the standard deviation of ``d − d̂`` after each update."""
        return np.sqrt(self.P_post[:, 5, 5])


# ---------------------------------------------------------------------------- estimators
class Estimator(Protocol):
    """What a policy needs from a state estimator (implemented by :class:`KalmanFilter`).

    Call order per sample ``k``: ``update(y_k)`` → ``ẑ_{k|k}`` (the controller's state), apply
    ``u_k``, ``predict(u_k)``. ``reset`` starts all rows at ``k = 0`` with the prior mean.
    """

    n_rows: int

    def reset(self, z0_mean: Any, n_rows: int | None = None) -> None: ...

    def update(self, y: Any) -> np.ndarray: ...

    def predict(self, u: Any) -> np.ndarray: ...

    @property
    def estimate(self) -> np.ndarray: ...


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


class KalmanFilter:
    """Batched Kalman filter of the EMA (steady-state or time-varying), module docstring.

    All rows (episodes) share the sample index ``k``, the covariance recursion and the gains;
    the estimates are an (n_rows, 6) array updated with one matrix product per call.

    Args:
        model (EMAModel): Plant; ``A``, ``B`` for the covariance recursion,
            :meth:`EMAModel.step` for the mean.
        sensors (sequence of str or SensorModel, default ("i_m", "theta_l", "d")): Measured
            outputs (a :class:`SensorModel` also sets their noise).
        noise (NoiseModel, optional): Process noise (default ``NoiseModel()``: σ_w = 0.01 rad,
            σ_d = 1e-4 K).
        kind ({"steady", "time_varying"}): ``"steady"``: fixed gain ``M_∞`` from the dual DARE.
            ``"time_varying"``: the gain ``M_k = P_{k|k−1} Cᵀ S_k⁻¹`` of the covariance recursion
            from ``P0`` (optimal for a Gaussian ``z_0 ~ N(z0_mean, P0)``).
        structure ({"auto", "augmented", "plant"}): ``"augmented"``: filter of the 6-state ``z``.
            ``"plant"``: filter of the 5 plant states and ``d`` propagated open loop (zero d-row
            of the gain; requires ``"d"`` not measured and ``A2 = 0``). ``"auto"``:
            ``"augmented"`` if ``"d"`` is measured, else ``"plant"``.
        P0 (array_like (6, 6), optional): Covariance of the prior ``z_0 ~ N(z0_mean, P0)``
            (a-priori at ``k = 0``), symmetric PSD. Default: the stationary a-priori covariance
            when the structure has one (augmented, detectable), else ``blkdiag(P_x∞, 0)`` (plant
            part stationary, ``d_0`` known exactly, e.g. the winding at ambient temperature).

    Attributes:
        C (float64 array (p, 6)): Output matrix of the sensors.
        V (float64 array (p, p)): Measurement-noise covariance.
        W (float64 array (6, 6)): Process-noise covariance.
        A (float64 array (6, 6)): The model's state matrix.
        B (float64 array (6, 1)): The model's input matrix.
        steady (SteadyStateKalman or None): Steady-state solution of the filtered part: 6-state
            for ``"augmented"`` (``None`` if not detectable, only possible with
            ``kind="time_varying"``), 5-state (on ``x``) for ``"plant"``.
        steady_gain (ndarray (6, p) or None): ``M_∞`` embedded in ``z`` (zero d-row for
            ``"plant"``).
        n_rows (int): Number of rows.
        k (int): Sample index of the current estimate.

    Raises:
        ValueError: Bad ``model``, ``sensors``, ``noise``, ``kind``, ``structure`` or ``P0``;
            ``"plant"`` with ``"d"`` measured or ``A2 ≠ 0``.
        NotDetectableError: ``kind="steady"`` with ``structure="augmented"`` and ``(A, C)`` not
            detectable (e.g. no ``"d"`` sensor with ``T0 > 0``): the message names the sensors
            and the mode.
    """

    def __init__(
        self,
        model: EMAModel,
        sensors: Sequence[str] | SensorModel = DEFAULT_SENSORS,
        noise: NoiseModel | None = None,
        kind: str = "steady",
        structure: str = "auto",
        P0: Any = None,
    ) -> None:
        if not isinstance(model, EMAModel):
            raise ValueError(f"model must be an EMAModel, got {type(model).__name__}")
        sm = sensors if isinstance(sensors, SensorModel) else SensorModel(tuple(check_sensors(sensors)))
        if noise is None:
            noise = NoiseModel()
        if not isinstance(noise, NoiseModel):
            raise ValueError(f"noise must be a NoiseModel, got {type(noise).__name__}")
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
        if structure == "auto":
            structure = "augmented" if sm.measures_d else "plant"
        if structure == "plant":
            if sm.measures_d:
                raise ValueError(
                    "structure='plant' propagates d open loop and cannot use the 'd' sensor; "
                    f"sensors {list(sm.sensors)}: use structure='augmented'"
                )
            if np.any(np.asarray(model.A2) != 0.0):
                raise ValueError("structure='plant' requires A2 = 0 (d must not feed back into the plant)")
        self.model = model
        self.sensor_model = sm
        self.sensors = sm.sensors
        self.noise = noise
        self.kind = kind
        self.structure = structure
        self.A = np.array(model.A)
        self.B = np.array(model.B)
        self.C = np.array(sm.C)
        self.V = np.array(sm.V)
        self.W = noise.W(model)
        self.p = sm.p
        self._AT = np.ascontiguousarray(self.A.T)

        # Steady-state solution of the part that is filtered.
        self.steady: SteadyStateKalman | None
        self.steady_gain: np.ndarray | None
        if structure == "augmented":
            try:
                self.steady = steady_state_kalman(self.A, self.C, self.W, self.V, sensors=sm.sensors)
            except NotDetectableError as exc:
                if kind == "steady":
                    raise NotDetectableError(
                        f"{exc} — the 6-state steady-state filter needs a temperature sensor ('d' in "
                        "sensors) or a stable thermal mode (T0 < 0); use structure='plant' (5-state "
                        "filter, d propagated open loop) or kind='time_varying'",
                        sm.sensors, exc.modes,
                    ) from None
                self.steady = None
            self.steady_gain = None if self.steady is None else self.steady.M.copy()
        else:
            Cx = self.C[:, :5]
            self.steady = steady_state_kalman(self.A[:5, :5], Cx, self.W[:5, :5], self.V, sensors=sm.sensors)
            self.steady_gain = np.vstack([self.steady.M, np.zeros((1, self.p))])

        if P0 is None:
            if structure == "augmented" and self.steady is not None:
                P0 = self.steady.P_prior
            else:
                Px = self.steady.P_prior if structure == "plant" else steady_state_kalman(
                    self.A[:5, :5], self.C[:, :5], self.W[:5, :5], self.V).P_prior
                P0 = np.zeros((6, 6))
                P0[:5, :5] = Px
        self.P0 = self._check_P0(P0)
        self.n_rows = 0
        self.k = 0
        self._z: np.ndarray | None = None
        self._P: np.ndarray | None = None
        self._posterior = False
        self._e: np.ndarray | None = None
        self._S: np.ndarray | None = None
        self._M: np.ndarray | None = None

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _check_P0(P0: Any) -> np.ndarray:
        try:
            P = np.array(P0, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"P0 must be a 6x6 symmetric positive semidefinite matrix, got {P0!r}") from None
        if P.shape != (6, 6) or not np.all(np.isfinite(P)):
            raise ValueError(f"P0 must be a finite 6x6 matrix, got shape {P.shape}")
        scale = max(1e-300, float(np.abs(P).max()))
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * scale):
            raise ValueError("P0 must be symmetric")
        P = _sym(P)
        if np.linalg.eigvalsh(P).min() < -1e-10 * scale:
            raise ValueError("P0 must be positive semidefinite")
        P.setflags(write=False)
        return P

    def _gain(self, P_prior: np.ndarray, S: np.ndarray) -> np.ndarray:
        if self.kind == "steady":
            return self.steady_gain
        if self.structure == "augmented":
            return np.linalg.solve(S, self.C @ P_prior).T
        Mx = np.linalg.solve(S, self.C[:, :5] @ P_prior[:5, :5]).T
        return np.vstack([Mx, np.zeros((1, self.p))])

    def _measurement_step(self, P_prior: np.ndarray):
        S = _sym(self.C @ P_prior @ self.C.T + self.V)
        M = self._gain(P_prior, S)
        I_MC = np.eye(6) - M @ self.C
        P_post = _sym(I_MC @ P_prior @ I_MC.T + M @ self.V @ M.T)
        return S, M, P_post

    def _time_step(self, P_post: np.ndarray) -> np.ndarray:
        return _sym(self.A @ P_post @ self.A.T + self.W)

    def _need_reset(self) -> None:
        if self._z is None:
            raise RuntimeError("call reset(z0_mean, n_rows) before update() or predict()")

    # ------------------------------------------------------------------ API
    def reset(self, z0_mean: Any = None, n_rows: int | None = None) -> None:
        """Start all rows at ``k = 0``: ``ẑ_{0|−1} = z0_mean``, ``P_{0|−1} = P0``.

        Args:
            z0_mean (array_like (6,) or (n_rows, 6), optional): Prior mean of ``z_0`` (default
                zeros).
            n_rows (int, optional): Number of rows (episodes); inferred from a 2-D ``z0_mean``,
                else 1.

        Raises:
            ValueError: Wrong shape, non-finite mean, or ``n_rows`` inconsistent with ``z0_mean``.
        """
        if n_rows is not None and (isinstance(n_rows, bool) or not isinstance(n_rows, (int, np.integer)) or n_rows < 1):
            raise ValueError(f"n_rows must be a positive integer, got {n_rows!r}")
        z0 = np.zeros(6) if z0_mean is None else np.array(z0_mean, dtype=np.float64)
        if z0.ndim == 1 and z0.shape == (6,):
            z = np.tile(z0, (1 if n_rows is None else int(n_rows), 1))
        elif z0.ndim == 2 and z0.shape[1] == 6:
            if n_rows is not None and z0.shape[0] != n_rows:
                raise ValueError(f"z0_mean has {z0.shape[0]} rows but n_rows = {n_rows}")
            z = z0.copy()
        else:
            raise ValueError(f"z0_mean must have shape (6,) or (n_rows, 6), got {z0.shape}")
        if not np.all(np.isfinite(z)):
            raise ValueError("z0_mean must be finite")
        self._z = np.ascontiguousarray(z)
        self.n_rows = z.shape[0]
        self.k = 0
        self._P = np.array(self.P0)
        self._posterior = False
        self._e = self._S = self._M = None

    def update(self, y: Any) -> np.ndarray:
        """Measurement update at sample ``k``: return the filtered estimate ``ẑ_{k|k}``.

        Args:
            y (array_like (n_rows, p), or (p,) when n_rows == 1): Measurements ``y_k`` in the
                order of ``sensors``.

        Returns:
            ndarray (n_rows, 6), or (6,) for a 1-D ``y``: the filtered estimate
                ``ẑ_{k|k} = ẑ_{k|k−1} + M_k (y_k − C ẑ_{k|k−1})``.

        Raises:
            RuntimeError: Before :meth:`reset`, or a second update at the same ``k`` (call
                :meth:`predict`).
            ValueError: Wrong shape or non-finite ``y``.
        """
        self._need_reset()
        if self._posterior:
            raise RuntimeError(f"update() was already called at k = {self.k}; call predict(u) first")
        Y = np.asarray(y, dtype=np.float64)
        one = Y.ndim == 1
        if one:
            if self.n_rows != 1:
                raise ValueError(f"y must have shape ({self.n_rows}, {self.p}), got {Y.shape}")
            Y = Y[None, :]
        if Y.shape != (self.n_rows, self.p):
            raise ValueError(f"y must have shape ({self.n_rows}, {self.p}) (sensors {list(self.sensors)}), got {np.shape(y)}")
        if not np.all(np.isfinite(Y)):
            raise ValueError("y must be finite")
        S, M, P_post = self._measurement_step(self._P)
        e = Y - self._z @ self.C.T
        self._z = self._z + e @ M.T
        self._P, self._S, self._M, self._e = P_post, S, M, e
        self._posterior = True
        return self._z[0].copy() if one else self._z.copy()

    def predict(self, u: Any) -> np.ndarray:
        """Time update with the applied input ``u_k``: return ``ẑ_{k+1|k}`` and advance ``k``.

        ``ẑ_{k+1|k} = model.step(ẑ, u_k)`` (``A ẑ + B u_k`` for the linear model) from
        ``ẑ_{k|k}``, or from ``ẑ_{k|k−1}`` when no measurement arrived at ``k`` (update skipped);
        ``P ← A P Aᵀ + W``.

        Args:
            u (float or array_like (n_rows,) or (n_rows, 1)): The input actually applied (rad),
                e.g. after clipping.

        Raises:
            RuntimeError: Before :meth:`reset`.
            ValueError: Wrong shape or non-finite ``u``.
        """
        self._need_reset()
        U = np.asarray(u, dtype=np.float64)
        if U.ndim == 0:
            U = np.full(self.n_rows, float(U))
        elif U.shape in ((self.n_rows,), (self.n_rows, 1)):
            U = U.reshape(self.n_rows)
        else:
            raise ValueError(f"u must be a scalar or have shape ({self.n_rows},) or ({self.n_rows}, 1), got {U.shape}")
        if not np.all(np.isfinite(U)):
            raise ValueError("u must be finite")
        self._z = self.model.step(self._z, U)
        self._P = self._time_step(self._P)
        self._posterior = False
        self.k += 1
        return self._z.copy()

    # ------------------------------------------------------------------ read-outs
    @property
    def estimate(self) -> np.ndarray:
        """Current estimate (n_rows, 6): ``ẑ_{k|k}`` after :meth:`update`, ``ẑ_{k|k−1}`` after
        :meth:`predict` / :meth:`reset`."""
        self._need_reset()
        return self._z.copy()

    @property
    def P(self) -> np.ndarray:
        """Error covariance (6, 6) of :attr:`estimate`, shared by all rows."""
        self._need_reset()
        return self._P.copy()

    @property
    def drift_std(self) -> float:
        """``sqrt(P[5, 5])``: standard deviation of the temperature error ``d − d̂`` now."""
        self._need_reset()
        return float(math.sqrt(max(self._P[5, 5], 0.0)))

    @property
    def innovation(self) -> np.ndarray:
        """Last innovation ``e_k = y_k − C ẑ_{k|k−1}`` (n_rows, p)."""
        if self._e is None:
            raise RuntimeError("no innovation yet: call update(y)")
        return self._e.copy()

    @property
    def innovation_cov(self) -> np.ndarray:
        """Its covariance ``S_k = C P_{k|k−1} Cᵀ + V`` (p, p)."""
        if self._S is None:
            raise RuntimeError("no innovation yet: call update(y)")
        return self._S.copy()

    @property
    def gain(self) -> np.ndarray:
        """Filter gain ``M_k`` (6, p) used by the last update."""
        if self._M is None:
            raise RuntimeError("no gain yet: call update(y)")
        return self._M.copy()

    def nis(self) -> np.ndarray:
        """Normalised innovation squared ``e_kᵀ S_k⁻¹ e_k`` per row (n_rows,); ~ χ²(p) if consistent."""
        e = self.innovation
        return np.einsum("ij,ij->i", e, np.linalg.solve(self._S, e.T).T)

    def covariance_sequence(self, N: int, P0: Any = None) -> CovarianceSequence:
        """Covariances and gains over ``N`` samples from ``P0`` (default :attr:`P0`), with a
        measurement at every sample; the filter's state is not touched.

        Raises:
            ValueError: ``N`` not a positive integer or a bad ``P0``.
        """
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
            raise ValueError(f"N must be a positive integer, got {N!r}")
        P = self.P0 if P0 is None else self._check_P0(P0)
        out_prior = np.empty((N, 6, 6))
        out_post = np.empty((N, 6, 6))
        out_M = np.empty((N, 6, self.p))
        out_S = np.empty((N, self.p, self.p))
        for k in range(int(N)):
            out_prior[k] = P
            S, M, Pp = self._measurement_step(P)
            out_post[k], out_M[k], out_S[k] = Pp, M, S
            P = self._time_step(Pp)
        return CovarianceSequence(out_prior, out_post, out_M, out_S)

    def __repr__(self) -> str:
        return (
            f"KalmanFilter(sensors={list(self.sensors)}, kind={self.kind!r}, structure={self.structure!r}, "
            f"sigma_w={self.noise.sigma_w}, sigma_d={self.noise.sigma_d})"
        )


# ---------------------------------------------------------------------------- from an env's configuration
#: Measurement-noise floor (in each sensor's unit) for a sensor the env measures exactly (σ = 0):
#: the filter needs an invertible V.
EXACT_SENSOR_STD = 1e-6


def initial_state_prior(config: Any) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the env's initial state ``z_0`` (:class:`ema_env.config.EnvConfig`):
    ``initial_state="rest"``: zero and zero; ``"random"``: ``θ_l ~ U(−θ, θ)``, ``ω_l ~ U(−ω, ω)``
    (variances θ²/3, ω²/3), ``θ_m = n θ_l``, ``ω_m = n ω_l`` (``n = N_cl N_cm``, exactly
    correlated), ``i_m = 0``, ``d ~ U(0, d)`` (mean d/2, variance d²/12), independent."""
    mean, cov = np.zeros(6), np.zeros((6, 6))
    if config.initial_state == "random":
        p = config.model.params
        n = p.N_cl * p.N_cm
        th, om, d = (config.init_kwargs[k] for k in ("theta", "omega", "d"))
        g_th = np.array([0.0, n, 0.0, 1.0, 0.0, 0.0])
        g_om = np.array([0.0, 0.0, n, 0.0, 1.0, 0.0])
        cov += np.outer(g_th, g_th) * th**2 / 3.0 + np.outer(g_om, g_om) * om**2 / 3.0
        mean[5], cov[5, 5] = d / 2.0, d**2 / 12.0
    return mean, cov


def kalman_filter_for(config: Any, kind: str = "time_varying", structure: str = "auto") -> KalmanFilter:
    """The Kalman filter of an env that shows ``y`` (``observation="output"``): its sensors and
    measurement noise (a σ of 0, an exact sensor, becomes :data:`EXACT_SENSOR_STD`), its process
    noise (``process_noise``, ``temperature_noise``) and, as the prior, the distribution of its
    initial state (:func:`initial_state_prior`). ``kind="time_varying"`` (default: optimal from that
    prior) or ``"steady"``; ``structure`` as :class:`KalmanFilter` (``"auto"``: the 6-state filter
    with a temperature sensor, else the 5 plant states and ``d`` propagated).

    Raises:
        ValueError: the config does not observe an output.
        NotDetectableError: a steady filter the sensors cannot support.
    """
    if config.observation != "output":
        raise ValueError("kalman_filter_for needs an env with observation='output' (it shows y, not the state)")
    std = [max(float(s), EXACT_SENSOR_STD) for s in config.sensor_std]
    sensors = SensorModel(tuple(config.sensors), std=std)
    noise = NoiseModel(sigma_w=config.process_std, sigma_d=config.temperature_std)
    _, P0 = initial_state_prior(config)
    return KalmanFilter(config.model, sensors, noise, kind=kind, structure=structure,
                        P0=P0 if kind == "time_varying" else None)
