"""The EMA plant with winding-temperature degradation, continuous and zero-order-hold discrete.

This module is the single definition of the model: the environment, the vector environment and
the controllers all read their matrices from :class:`EMAModel`.

Continuous model (paper eqs. (1)-(3) in continuous time, (40)-(43)):

    ẋ = A1c x + A2c d + B1c u,        x = [i_m, θ_m, ω_m, θ_l, ω_l]ᵀ,  u = θ_ref
    ḋ = R0 g(i_m) + T0 d,             g(i) = i ("linear", eq. (3)) or |i| ("abs", eq. (43))

With ``g(i) = i`` the augmented state ``z = [x; d]`` obeys ``ż = Ac z + Bc u`` with
``Ac = [[A1c, A2c], [A3c, A4c]]``, ``Bc = [B1c; 0]``, ``A3c = [R0, 0, 0, 0, 0]``, ``A4c = T0``.
Its exact zero-order-hold discretisation at sample time ``dt`` is

    [[A, B], [0, I]] = expm([[Ac, Bc], [0, 0]] · dt),    z_{k+1} = A z_k + B u_k,

with blocks ``A = [[A1, A2], [A3, A4]]`` and ``B = [B1; B2]``. ``B2`` (the heating of the winding
by the input within one sample) is not zero, although the paper's form (3) drops it.

With ``g(i) = |i|`` the plant part ``x_{k+1} = A1 x_k + B1 u_k`` is still exact (``A2c`` must be
zero), and the temperature is integrated over the sample from the exact intra-sample current:

    d_{k+1} = e^{T0·dt} d_k + R0 ∫_0^dt e^{T0(dt-s)} |i_m(s)| ds,
    i_m(s)  = e1ᵀ (e^{A1c s} x_k + ∫_0^s e^{A1c σ} dσ B1c u_k),

by composite Gauss-Legendre quadrature on ``abs_panels`` panels of ``abs_nodes`` nodes each
(accurate to better than 1e-4 relative against ``scipy.integrate.solve_ivp``; see the tests).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg

from .params import EMAParameters
from .validate import choice, integer, not_text, positive_real

__all__ = ["EMAModel", "THERMAL_MODELS", "abs_quadrature", "continuous_blocks"]

THERMAL_MODELS = ("linear", "abs")


def continuous_blocks(p: EMAParameters) -> dict[str, np.ndarray]:
    """Continuous-time blocks of eqs. (40)-(43).

    Returns ``A1c`` (5×5, eq. (40) with ``K_c`` read as the back-emf coefficient ``K_e``),
    ``B1c`` (5×1, eq. (41)), ``A3c`` (1×5) and ``A4c`` (1×1) of the linear thermal model
    ``ḋ = R0 i_m + T0 d`` (eq. (43) with ``g(i) = i``).
    """
    A1c = np.array(
        [
            [-p.R_tt / p.L_tt, -p.K_p1 * p.K_p2 / p.L_tt, -(p.K_p1 + p.K_e) / p.L_tt, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [
                p.K_t / p.J_m,
                -p.K_cs / (p.J_m * p.N_cm**2),
                -p.b_m / p.J_m,
                p.K_cs * p.N_cl / (p.J_m * p.N_cm),
                0.0,
            ],
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [
                0.0,
                p.K_cs * p.N_cl / (p.J_l * p.N_cm),
                0.0,
                -(p.K_l + p.K_cs * p.N_cl**2) / p.J_l,
                -p.b_l / p.J_l,
            ],
        ]
    )
    B1c = np.array([[p.K_p1 * p.K_p2 * p.N_cm / (p.L_tt * p.N_cl)], [0.0], [0.0], [0.0], [0.0]])
    A3c = np.array([[p.R0, 0.0, 0.0, 0.0, 0.0]])
    A4c = np.array([[p.T0]])
    return {"A1c": A1c, "B1c": B1c, "A3c": A3c, "A4c": A4c}


@lru_cache(maxsize=32)
def abs_quadrature(params: EMAParameters, dt: float, panels: int = 200, nodes: int = 4):
    """Nodes ``s_j`` and weights of ``R0 ∫_0^dt e^{T0(dt-s)} |i_m(s)| ds`` (composite
    Gauss-Legendre, ``panels × nodes`` nodes), cached per parameter set.

    Returns ``(s, ix, iu, iw)``: ``i_m(s_j) = x_k · ix[:, j] + u_k · iu[j]`` with
    ``ix[:, j] = (e1ᵀ e^{A1c s_j})ᵀ`` (5, n) and ``iu[j] = e1ᵀ ∫_0^{s_j} e^{A1c σ} dσ B1c`` (n,),
    both from one batched ``expm``; ``iw[j] = R0 w_j e^{T0(dt − s_j)}``. Read-only arrays.
    """
    blocks = continuous_blocks(params)
    g, w = np.polynomial.legendre.leggauss(nodes)
    h = dt / panels
    left = np.arange(panels)[:, None] * h
    s = (left + 0.5 * h * (g[None, :] + 1.0)).ravel()
    ws = np.tile(0.5 * h * w, panels)
    M = np.zeros((s.size, 6, 6))
    M[:, :5, :5] = blocks["A1c"]
    M[:, :5, 5:] = blocks["B1c"]
    Ms = scipy.linalg.expm(M * s[:, None, None])
    ix = np.ascontiguousarray(Ms[:, 0, :5].T)
    iu = np.ascontiguousarray(Ms[:, 0, 5])
    iw = np.ascontiguousarray(params.R0 * ws * np.exp(params.T0 * (dt - s)))
    for arr in (s, ix, iu, iw):
        arr.setflags(write=False)
    return s, ix, iu, iw


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


class EMAModel:
    """Augmented EMA + winding model and its exact ZOH discretisation.

    Args:
        params: Table 1 constants and thermal coefficients (default: the paper's).
        dt: sample time ``Ts`` in seconds (paper: 0.01), > 0.
        thermal_model: ``"linear"`` (``g(i) = i``, affine model (3), exact ZOH) or ``"abs"``
            (``g(i) = |i|``, eq. (43) literally).
        A2c: continuous coupling degradation → plant, shape (5,) or (5, 1); zero in the EMA
            example (default). Must be zero with ``thermal_model="abs"``.
        abs_panels, abs_nodes: quadrature of the ``"abs"`` thermal integral (see module doc).

    Attributes (read-only float64 arrays):
        Ac (6×6), Bc (6×1): continuous augmented model; A1c, A2c, A3c, A4c, B1c its blocks.
        A (6×6), B (6×1): discrete augmented model; A1 (5×5), A2 (5×1), A3 (1×5), A4 (1×1),
            B1 (5×1), B2 (1×1) its blocks.
        C1 (1×5): tracked output ``y = θ_l`` (eq. (42)); C (1×6) = [C1, 0] on ``z``.
        E (1×6): ``[A3, A4 − I]``: the rate of degradation ``Δd_k = E z_k + B2 u_k`` (eq. (5)
            plus the input term the paper drops).
        dt, thermal_model, params.

    Raises:
        ValueError: on an invalid ``dt``, ``thermal_model``, ``A2c`` or quadrature setting.
    """

    n_x = 5
    n_d = 1
    n_z = 6
    n_u = 1
    #: index of the tracked output in ``x``: ``C1 x = x[output_index] = θ_l`` (eq. (42)).
    output_index = 3

    def __init__(
        self,
        params: EMAParameters | None = None,
        dt: float = 0.01,
        thermal_model: str = "linear",
        A2c: Any = None,
        abs_panels: int = 200,
        abs_nodes: int = 4,
    ) -> None:
        if params is None:
            params = EMAParameters()
        if not isinstance(params, EMAParameters):
            raise ValueError(f"params must be an EMAParameters, got {type(params).__name__}")
        dt = positive_real("dt", dt, unit="seconds")
        choice("thermal_model", thermal_model, THERMAL_MODELS)
        abs_panels = integer("abs_panels", abs_panels, minimum=1)
        abs_nodes = integer("abs_nodes", abs_nodes, minimum=1)
        self.params = params
        self.dt = dt
        self.thermal_model = thermal_model

        blocks = continuous_blocks(params)
        if A2c is None:
            A2c_arr = np.zeros((5, 1))
        else:
            not_text("A2c", A2c, "a finite array of shape (5,) or (5, 1)")
            if np.iscomplexobj(A2c):
                raise ValueError(f"A2c must be real, got {A2c!r}")
            try:
                A2c_arr = np.asarray(A2c, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"A2c must be a finite array of shape (5,) or (5, 1), got {A2c!r}") from None
            if A2c_arr.shape not in ((5,), (5, 1)) or not np.all(np.isfinite(A2c_arr)):
                raise ValueError(
                    f"A2c must be a finite array of shape (5,) or (5, 1), got shape "
                    f"{A2c_arr.shape}"
                )
            A2c_arr = A2c_arr.reshape(5, 1)
        if thermal_model == "abs" and np.any(A2c_arr != 0.0):
            raise ValueError(
                "A2c must be zero with thermal_model='abs': the plant part is integrated exactly "
                "only when the temperature does not feed back into it"
            )
        self.A1c = _readonly(blocks["A1c"])
        self.B1c = _readonly(blocks["B1c"])
        self.A2c = _readonly(A2c_arr)
        self.A3c = _readonly(blocks["A3c"])
        self.A4c = _readonly(blocks["A4c"])
        self.Ac = _readonly(np.block([[self.A1c, self.A2c], [self.A3c, self.A4c]]))
        self.Bc = _readonly(np.vstack([self.B1c, np.zeros((1, 1))]))

        _check_finite_continuous(self.Ac, self.Bc, params)
        # Exact ZOH of the augmented system: expm of the (n+m)x(n+m) block matrix.
        M = np.zeros((7, 7))
        M[:6, :6] = self.Ac
        M[:6, 6:] = self.Bc
        with np.errstate(over="ignore", invalid="ignore"):
            Md = scipy.linalg.expm(M * self.dt)
        if not np.all(np.isfinite(Md)):
            growth = _growth_rate(self.Ac)
            why = (f"its growth rate {growth:.4g} 1/s (T0 = {params.T0:g}) times dt is {growth * self.dt:.4g}, "
                   "beyond exp's range (709)" if growth * self.dt > 700 else
                   f"its fastest mode is {_fastest_rate(self.Ac):.4g} 1/s")
            raise ValueError(
                f"dt = {self.dt!r} s: the zero-order-hold discretisation of the model overflows "
                f"(non-finite A, B): {why}; choose a smaller dt"
                + _changed(params, " or less extreme parameters")
            )
        self.A = _readonly(Md[:6, :6])
        self.B = _readonly(Md[:6, 6:])
        self.A1 = _readonly(self.A[:5, :5])
        self.A2 = _readonly(self.A[:5, 5:])
        self.A3 = _readonly(self.A[5:, :5])
        self.A4 = _readonly(self.A[5:, 5:])
        self.B1 = _readonly(self.B[:5])
        self.B2 = _readonly(self.B[5:])
        C1 = np.zeros((1, 5))
        C1[0, self.output_index] = 1.0
        self.C1 = _readonly(C1)
        self.C = _readonly(np.hstack([self.C1, np.zeros((1, 1))]))
        self.E = _readonly(np.hstack([self.A3, self.A4 - np.eye(1)]))

        # Row-major step matrices: z_next = z @ _AT + u * _b  (batched over leading axes).
        self._AT = np.ascontiguousarray(self.A.T)
        self._b = np.ascontiguousarray(self.B[:, 0])
        self._A1T = np.ascontiguousarray(self.A1.T)
        self._b1 = np.ascontiguousarray(self.B1[:, 0])
        self._a4 = float(self.A4[0, 0])
        # Stacked step matrix: [z, u] @ _ABT = z Aᵀ + u Bᵀ (one matmul for a batch).
        self._ABT = np.ascontiguousarray(np.vstack([self.A.T, self.B.T]))
        self.abs_panels = abs_panels
        self.abs_nodes = abs_nodes
        if thermal_model == "abs":
            self._setup_abs_quadrature(abs_panels, abs_nodes)

    # ------------------------------------------------------------------ thermal quadrature
    def _setup_abs_quadrature(self, panels: int, nodes: int) -> None:
        """Nodes and weights of the ``"abs"`` thermal integral (:func:`abs_quadrature`)."""
        self._quad_s, self._ix, self._iu, self._iw = abs_quadrature(self.params, self.dt, panels, nodes)
        # Stacked form for batches w = [z, u]: i_m at the nodes = w @ _iw7 (row 5, for d, is zero).
        self._iw7 = np.zeros((7, self._quad_s.size))
        self._iw7[:5] = self._ix
        self._iw7[6] = self._iu

    # ------------------------------------------------------------------ simulation
    def step(self, z: np.ndarray, u: Any) -> np.ndarray:
        """One sample of the simulated model: ``z_{k+1}`` from ``z_k`` and the held input ``u_k``.

        Args:
            z: state(s), shape (6,) or (batch, 6), float64.
            u: input(s) in rad, a scalar or shape (batch,).

        Returns:
            ``z_{k+1}``, same shape as ``z``. ``"linear"``: ``A z + B u``. ``"abs"``: plant part
            ``A1 x + B1 u`` and temperature from the quadrature of the module docstring.
        """
        if type(u) is not float:
            u = np.asarray(u, dtype=np.float64)[..., None]
        if self.thermal_model == "linear":
            return z @ self._AT + u * self._b
        x = z[..., :5]
        out = np.empty_like(z)
        out[..., :5] = x @ self._A1T + u * self._b1
        i_nodes = x @ self._ix + u * self._iu
        out[..., 5] = self._a4 * z[..., 5] + np.abs(i_nodes) @ self._iw
        return out

    def step_stacked(self, w: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """:meth:`step` for a batch stored as rows ``w = [z_k, u_k]`` (shape (batch, 7)).

        Same result as ``step(w[:, :6], w[:, 6])``; for ``"linear"`` it is one matrix product.
        ``out`` (batch, 6), if given, receives the result (it may be a strided view).
        """
        if out is None:
            out = np.empty((w.shape[0], 6))
        if self.thermal_model == "linear":
            np.matmul(w, self._ABT, out=out)
            return out
        out[:, :5] = w @ self._ABT[:, :5]  # A2 = 0 here: x_{k+1} = A1 x_k + B1 u_k
        i_nodes = w @ self._iw7
        out[:, 5] = self._a4 * w[:, 5] + np.abs(i_nodes, out=i_nodes) @ self._iw
        return out

    def terminal_delta_d(self, z: np.ndarray) -> np.ndarray:
        """``Δd_N = A3 x_N + (A4 − I) d_N`` (docs/model.md §2), shape ``z.shape[:-1]``."""
        return z @ self.E[0]

    # ------------------------------------------------------------------ analysis
    def impulse_l1_gains(self, rtol: float = 1e-12, max_steps: int = 200_000) -> np.ndarray:
        """Peak-to-peak gains of the plant part, ``Σ_{k≥0} |A1^k B1|`` per state (shape (5,)).

        From rest, with ``|u_k| ≤ a`` for all ``k``, the sampled plant state obeys
        ``|x_k[i]| ≤ a · gains[i]`` (the ℓ1 norm of the impulse response bounds the ℓ∞ gain).

        The terms ``k < K`` are summed exactly; the tail ``k ≥ K`` is bounded from the modal
        expansion ``A1^k B1 = Σ_j v_j λ_j^k c_j`` (``c = V⁻¹B1``) by
        ``Σ_j |v_j c_j| |λ_j|^K / (1 − |λ_j|)``, the triangle inequality. ``K`` grows until that
        tail is below ``rtol`` of the sum, or until ``max_steps`` (small ``dt``: the response then
        spans many samples); the result is an upper bound for any ``dt`` and equal to the sum to
        ``rtol`` when the tail is dominated by one real mode (it is for the EMA: its slowest mode
        is real, about −0.87 1/s).

        Raises:
            ValueError: if ``A1`` is not Schur stable (no finite gain exists), naming the
                parameters changed from Table 1.
        """
        rho = float(np.max(np.abs(np.linalg.eigvals(self.A1))))
        if rho >= 1.0:
            raise ValueError(
                f"the plant part A1 is not Schur stable (spectral radius {rho:.6g}): the actuator does "
                "not come to rest, so no finite operating envelope exists"
                f"{_changed(self.params, '', prefix='; parameters changed from Table 1: ')} "
                "(the load must be held by a spring, K_cs > 0 and K_l > 0, or damped)"
            )
        tail = _ModalTail(self.A1, self.B1[:, 0])
        x = self.B1[:, 0].copy()  # the last term summed, k = steps − 1
        total = np.abs(x)
        # Advance 64 samples per iteration (powers of A1 by a precomputed block) for speed.
        A1T = self.A1.T
        powers = [np.eye(5)]
        for _ in range(63):
            powers.append(powers[-1] @ A1T)
        P = np.stack(powers[1:])  # (63, 5, 5): A1^1..A1^63 transposed
        A64T = powers[-1] @ A1T
        steps = 1
        while True:
            if tail.reliable:
                bound, excess = tail(steps)
                if np.all(excess <= rtol * total) or steps >= max_steps:
                    return total + bound
            elif steps >= max_steps or np.max(np.abs(x)) * 64 / (1.0 - rho**64) < 1e-3 * rtol * np.max(total):
                if steps >= max_steps:
                    raise ValueError(
                        f"dt = {self.dt!r} s: the plant's impulse response did not decay within "
                        f"{max_steps} samples and A1 is too close to defective to bound the rest; "
                        "choose a larger dt"
                    )
                return total
            block = x @ P  # terms k = steps … steps + 62
            total += np.abs(block).sum(axis=0)
            x = x @ A64T  # term k = steps + 63
            total += np.abs(x)
            steps += 64

    def __repr__(self) -> str:
        return f"EMAModel(dt={self.dt}, thermal_model={self.thermal_model!r}, params={self.params})"

    def __reduce__(self):
        return (
            _rebuild_model,
            (self.params, self.dt, self.thermal_model, np.array(self.A2c), self.abs_panels,
             self.abs_nodes),
        )


def _rebuild_model(params, dt, thermal_model, A2c, abs_panels, abs_nodes) -> EMAModel:
    return EMAModel(params, dt, thermal_model, A2c, abs_panels, abs_nodes)


class _ModalTail:
    """Upper bound of ``Σ_{k≥K} |A1^k b|`` from the modal expansion (see ``impulse_l1_gains``).

    ``__call__(K)`` returns ``(bound, excess)``: the bound per state and the part of it that does
    not come from the dominant mode. When the dominant mode is real, its own tail is exact, so
    ``excess`` bounds how much ``bound`` can overstate the true tail. ``reliable`` is False when
    the eigenvector basis is too ill-conditioned for the expansion to reproduce ``A1^64 b``.
    """

    def __init__(self, A1: np.ndarray, b: np.ndarray) -> None:
        lam, V = np.linalg.eig(A1)
        try:
            c = np.linalg.solve(V, b.astype(complex))
        except np.linalg.LinAlgError:
            self.reliable = False
            return
        self.mag = np.abs(lam)
        self.weight = np.abs(V * c[None, :])  # (5 states, 5 modes): |v_ij c_j|
        check = (V * (lam**64)[None, :]) @ c
        direct = np.linalg.matrix_power(A1, 64) @ b
        scale = max(np.max(np.abs(direct)), np.finfo(float).tiny)
        self.reliable = bool(np.max(np.abs(check.real - direct)) <= 1e-8 * max(scale, np.max(np.abs(b))))
        dominant = int(np.argmax(self.mag))
        self.others = np.ones(lam.size, dtype=bool)
        if abs(lam[dominant].imag) <= 1e-12 * self.mag[dominant]:
            self.others[dominant] = False

    def __call__(self, K: int) -> tuple[np.ndarray, np.ndarray]:
        per_mode = self.weight * (self.mag**K / (1.0 - self.mag))[None, :]
        return per_mode.sum(axis=1), per_mode[:, self.others].sum(axis=1)


def _fastest_rate(Ac: np.ndarray) -> float:
    with np.errstate(all="ignore"):
        return float(np.max(np.abs(np.linalg.eigvals(Ac))))


def _growth_rate(Ac: np.ndarray) -> float:
    with np.errstate(all="ignore"):
        return float(np.max(np.linalg.eigvals(Ac).real))


def _changed(params: EMAParameters, suffix: str, prefix: str = " (parameters changed from Table 1: ") -> str:
    """``" (parameters changed from Table 1: K_cs=0, K_l=0)"`` + suffix, or ``suffix`` alone."""
    default = EMAParameters()
    diff = [f"{k}={v!r}" for k, v in params.as_dict().items() if v != getattr(default, k)]
    if not diff:
        return suffix
    close = ")" if prefix.startswith(" (") else ""
    return f"{suffix}{prefix}{', '.join(diff)}{close}"


#: Which parameters enter each non-zero entry of the continuous model (eqs. (40), (41), (43)).
_ENTRY_PARAMETERS = {
    (0, 0): "R_tt/L_tt", (0, 1): "K_p1·K_p2/L_tt", (0, 2): "(K_p1 + K_e)/L_tt",
    (2, 0): "K_t/J_m", (2, 1): "K_cs/(J_m·N_cm²)", (2, 2): "b_m/J_m", (2, 3): "K_cs·N_cl/(J_m·N_cm)",
    (4, 1): "K_cs·N_cl/(J_l·N_cm)", (4, 3): "(K_l + K_cs·N_cl²)/J_l", (4, 4): "b_l/J_l",
    (5, 0): "R0", (5, 5): "T0",
}


def _check_finite_continuous(Ac: np.ndarray, Bc: np.ndarray, params: EMAParameters) -> None:
    """``ValueError`` naming the parameters behind any non-finite entry of ``Ac``/``Bc``."""
    if np.all(np.isfinite(Ac)) and np.all(np.isfinite(Bc)):
        return
    bad = [f"Ac[{i},{j}] = {_ENTRY_PARAMETERS.get((i, j), '?')}" for i, j in zip(*np.nonzero(~np.isfinite(Ac)))]
    if not np.all(np.isfinite(Bc)):
        bad.append("Bc[0] = K_p1·K_p2·N_cm/(L_tt·N_cl)")
    raise ValueError(
        "the continuous model overflows: " + ", ".join(bad) + " is not finite"
        + _changed(params, "", prefix="; parameters changed from Table 1: ")
    )
