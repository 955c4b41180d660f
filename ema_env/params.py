"""Physical parameters of the electro-mechanical actuator (Table 1 of the paper) and its winding.

Every constant of Table 1 is a named field of the frozen dataclass :class:`EMAParameters`, so a
user can override any of them (``EMAParameters(R_tt=0.2)`` or ``gym.make(..., R_tt=0.2)``). The
units are the paper's (inch-pound-force for torques, rad, s, A, V, H, Ω).

Two fields are not in Table 1 but in eq. (43): ``R0`` (heating coefficient of the winding,
K/(A·s)) and ``T0`` (signed thermal coefficient, 1/s). The paper prints ``+T0 d``; with the
printed value ``T0 = 1e-3`` the winding temperature grows without bound. Set ``T0 < 0`` for a
stable thermal time constant ``-1/T0``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .validate import finite_real

__all__ = ["EMAParameters", "PARAMETER_NAMES"]

# Fields that divide another quantity in eq. (40)-(41): they must be strictly positive.
_POSITIVE = ("J_l", "J_m", "L_tt", "N_cl", "N_cm")
# Fields that are physical magnitudes: they must be non-negative.
_NON_NEGATIVE = ("b_l", "b_m", "K_cs", "K_e", "K_l", "K_p1", "K_p2", "K_t", "R_tt", "R0")


@dataclass(frozen=True)
class EMAParameters:
    """Table 1 of the paper plus the thermal coefficients of eq. (43).

    Attributes:
        b_l: load damping (in·lbf/(rad/s)).
        b_m: motor damping (in·lbf/(rad/s)).
        K_cs: coupling stiffness (in·lbf/rad).
        K_e: back-emf coefficient (V/(rad/s)); printed ``K_c`` in row 1 of eq. (40).
        K_l: load stiffness (in·lbf/rad).
        K_p1: motor speed gain (V/(rad/s)).
        K_p2: motor position gain (1/s).
        K_t: motor torque coefficient (in·lbf/A).
        J_l: load inertia (in·lbf·s²).
        J_m: motor inertia (in·lbf·s²).
        L_tt: turn-to-turn inductance (H).
        R_tt: turn-to-turn resistance (Ω).
        N_cl: load coupling ratio (-).
        N_cm: motor coupling ratio (-).
        R0: winding heating coefficient of eq. (43) (K/(A·s)).
        T0: signed thermal coefficient of eq. (43) (1/s); the paper's ``+1e-3`` is unstable.

    Raises:
        ValueError: if a field is not a finite real number (Python or numpy; not a bool or a
            complex number), or is zero/negative where the model
            divides by it (``J_l, J_m, L_tt, N_cl, N_cm``), or negative where it is a physical
            magnitude (all other fields except ``T0``).
    """

    b_l: float = 2.5e-1
    b_m: float = 1e-4
    K_cs: float = 1e5
    K_e: float = 1.1e-1
    K_l: float = 2e-3
    K_p1: float = 1.0
    K_p2: float = 1.0
    K_t: float = 1.01
    J_l: float = 2e-3
    J_m: float = 2.1e-3
    L_tt: float = 3e-4
    R_tt: float = 1.6e-1
    N_cl: float = 1.0
    N_cm: float = 1.0
    R0: float = 2.4e-1
    T0: float = 1e-3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = finite_real(f"EMAParameters.{f.name}", getattr(self, f.name))
            object.__setattr__(self, f.name, value)
        for name in _POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ValueError(
                    f"EMAParameters.{name} must be > 0 (it divides in eq. (40)-(41)), "
                    f"got {getattr(self, name)!r}"
                )
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0.0:
                raise ValueError(f"EMAParameters.{name} must be >= 0, got {getattr(self, name)!r}")

    def replace(self, **changes: Any) -> EMAParameters:
        """Return a copy with some fields changed; unknown names raise ``TypeError``."""
        unknown = set(changes) - set(PARAMETER_NAMES)
        if unknown:
            raise TypeError(
                f"unknown EMA parameter(s) {sorted(unknown)}; accepted: {list(PARAMETER_NAMES)}"
            )
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """The parameters as a plain ``{name: value}`` dictionary."""
        return dataclasses.asdict(self)


PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(EMAParameters))
