"""What the actuator's sensors measure, and how noisily: the measurement model ``y = C z + v``.

The paper assumes every state and the winding temperature measured; a real actuator measures
the motor current and the load position (the paper's output ``y = [i_m, θ_l]``, §4.1), perhaps
the winding temperature with a sensor, not the speeds, and every sensor is noisy. This module is
the one definition of the sensors, used by the environment (``observation="output"``) and by the
estimators of :mod:`controllers.estimation`.

Default measurement-noise standard deviations (:data:`DEFAULT_SENSOR_STD`); the paper gives none,
these are order-of-magnitude values of common hardware, to be replaced by a data sheet:

==========  ============  =======================================================================
sensor      σ             why
==========  ============  =======================================================================
i_m         0.01 A        Hall-effect or shunt + 12-bit ADC current sensing: ~10 mA rms, ≈ 0.5 %
                          of the ~2 A peaks of the paper's manoeuvres
θ_m, θ_l    4.43e-4 rad   quantisation of a 4096-count/rev (12-bit) encoder, q/√12, q = 2π/4096
ω_m, ω_l    0.0626 rad/s  backward difference of that encoder at Ts = 0.01 s, √2·(q/√12)/Ts
                          (treated as white; a real differenced signal is MA(1)-correlated;
                          a constant: recompute it for another Ts)
d           0.1 K         thermocouple / RTD channel (e.g. a 0.25 K-resolution thermocouple
                          converter: 0.25/√12 ≈ 0.07 K quantisation, plus amplifier noise)
==========  ============  =======================================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .validate import non_negative_real, positive_real

__all__ = [
    "SENSOR_NAMES",
    "SENSOR_UNITS",
    "DEFAULT_SENSORS",
    "DEFAULT_SENSOR_STD",
    "ENCODER_COUNTS",
    "check_sensors",
    "output_matrix",
    "sensor_std",
]

#: Names of the measurable components of ``z``, in the order of ``z``.
SENSOR_NAMES: tuple[str, ...] = ("i_m", "theta_m", "omega_m", "theta_l", "omega_l", "d")
SENSOR_UNITS: dict[str, str] = {
    "i_m": "A", "theta_m": "rad", "omega_m": "rad/s", "theta_l": "rad", "omega_l": "rad/s", "d": "K",
}
#: Motor current, load position and a winding-temperature sensor.
DEFAULT_SENSORS: tuple[str, ...] = ("i_m", "theta_l", "d")
#: Counts per revolution of the default position encoder (12 bit).
ENCODER_COUNTS = 4096
_Q_ENC = 2.0 * math.pi / ENCODER_COUNTS / math.sqrt(12.0)  # encoder quantisation std (rad)
#: Default measurement-noise standard deviations (module docstring: where they come from).
DEFAULT_SENSOR_STD: dict[str, float] = {
    "i_m": 0.01,
    "theta_m": _Q_ENC,
    "omega_m": math.sqrt(2.0) * _Q_ENC / 0.01,
    "theta_l": _Q_ENC,
    "omega_l": math.sqrt(2.0) * _Q_ENC / 0.01,
    "d": 0.1,
}


def check_sensors(sensors: Any, name: str = "sensors") -> tuple[str, ...]:
    """The sensor names as a tuple; ``ValueError`` naming ``name`` for an empty sequence, an
    unknown or a repeated name (the message lists the accepted names)."""
    if isinstance(sensors, str):
        sensors = (sensors,)
    try:
        names = tuple(sensors)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of names from {SENSOR_NAMES}, got {sensors!r}") from None
    if not names:
        raise ValueError(f"{name} must name at least one of {SENSOR_NAMES}, got an empty sequence")
    unknown = [s for s in names if not isinstance(s, str) or s not in SENSOR_NAMES]
    if unknown:
        raise ValueError(f"unknown sensor name(s) {unknown!r} in {name}; accepted: {list(SENSOR_NAMES)}")
    dup = sorted({s for s in names if names.count(s) > 1})
    if dup:
        raise ValueError(f"{name} must not repeat a name, got {list(names)} ({dup} repeated)")
    return names


def output_matrix(sensors: Sequence[str] = DEFAULT_SENSORS) -> np.ndarray:
    """Output matrix ``C`` (p × 6) with ``y = C z`` for the named sensors (row ``j`` picks
    ``sensors[j]``).

    Raises:
        ValueError: empty sequence, unknown or repeated name.
    """
    names = check_sensors(sensors)
    C = np.zeros((len(names), len(SENSOR_NAMES)))
    for j, s in enumerate(names):
        C[j, SENSOR_NAMES.index(s)] = 1.0
    return C


def sensor_std(sensors: Sequence[str], std: Any = None, *, allow_zero: bool = False, name: str = "std",
               ) -> tuple[float, ...]:
    """One standard deviation per sensor: ``std`` a mapping name → σ (missing names take
    :data:`DEFAULT_SENSOR_STD`), a sequence of one σ per sensor, or None (all defaults). Each σ
    finite and > 0 (≥ 0 with ``allow_zero``: an exact measurement).

    Raises:
        ValueError: naming ``name``, for a σ of a sensor not in ``sensors``, a sequence of the
            wrong length, or a σ out of range.
    """
    names = check_sensors(sensors)
    check = non_negative_real if allow_zero else positive_real
    if std is None:
        return tuple(DEFAULT_SENSOR_STD[s] for s in names)
    if isinstance(std, Mapping):
        extra = sorted(set(std) - set(names), key=str)
        if extra:
            raise ValueError(f"{name} given for {extra}, which are not among the sensors {list(names)}")
        return tuple(check(f"{name}[{s!r}]", std[s]) if s in std else DEFAULT_SENSOR_STD[s] for s in names)
    if isinstance(std, (str, bytes)):
        raise ValueError(f"{name} must be a mapping of sensor → σ or a sequence of {len(names)} numbers, got {std!r}")
    try:
        seq = list(std)
    except TypeError:
        raise ValueError(f"{name} must be a mapping or a sequence of {len(names)} numbers, got {std!r}") from None
    if len(seq) != len(names):
        raise ValueError(f"{name} must give {len(names)} values (one per sensor {list(names)}), got {len(seq)}")
    return tuple(check(f"{name}[{s!r}]", v) for s, v in zip(names, seq))
