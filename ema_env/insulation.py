"""Winding insulation ageing: Montsinger's rule, the ageing term of the cost and the life consumed.

Thermal ageing of electrical insulation follows an Arrhenius law; over the range of use it is
commonly approximated by Montsinger's rule (V. M. Montsinger, "Loading transformers by
temperature", Trans. AIEE 49, 1930): **the life halves for every 10 K rise of the hot-spot
temperature**. With the insulation's thermal class ``T_class`` — the temperature at which it
lasts its reference life ``L_ref`` — the life at a constant temperature ``T`` is
``L(T) = L_ref · 2^{(T_class − T)/10 K}``, and over a temperature history the consumed fraction
of life adds up (Miner's rule for ageing):

    consumed = Σ_k dt / L(T_k) = (dt / L_ref) · Σ_k 2^{(T_k − T_class)/10 K},   T_k = T_ambient + d_k

where ``d_k`` is the winding temperature above ambient of the environment. The winding ages at
ambient temperature too; what a controller decides is the **extra** life its heating consumes,
``extra = (dt / L_ref) · Σ_k (2^{(T_k − T_class)/10 K} − 2^{(T_ambient − T_class)/10 K})`` (negative
on the linear thermal model when a current "cools" the winding below ambient, a feature of that
model). ``aging_hours`` reports a fraction as hours of rated life (``fraction · L_ref``): the time
the insulation would have had to spend at its class temperature to age as much.

Constants (defaults, all parameters):

- ``T_class``: thermal class F, 155 °C (IEC 60085 thermal classes: A 105, E 120, B 130, F 155,
  H 180, N 200 °C); class F is the common class of servo-motor windings.
- ``L_ref``: 20 000 h, the reference endurance at which a thermal class is defined (IEC 60216-1,
  thermal endurance index at 20 000 h).
- ``T_ambient``: 40 °C, the standard maximum ambient of rotating machines (IEC 60034-1).
- ``halving``: 10 K (Montsinger).

The ageing term of the cost (env kwarg ``Q_life``, docs/model.md §2) is the step's **extra ageing
in seconds at ambient**: the winding held at ``d_{k+1}`` K above ambient for ``dt`` seconds ages as
much as ``dt · 2^{d_{k+1}/h}`` seconds at ambient, so the step's ageing beyond what the same time at
ambient costs is

    Δa_k = dt · (2^{d_{k+1}/h} − 1)        (:func:`ageing_increment`, h = ``life_halving``)

It depends on the halving ``h`` only, not on the class, the ambient or the rated life: those turn
seconds at ambient into a fraction of the rated life, ``Σ Δa_k · 2^{(T_ambient − T_class)/h} /
(3600 L_ref)`` (:meth:`InsulationModel.fraction_of_ambient_seconds`), which is
:meth:`InsulationModel.extra_consumed` of the same temperatures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["THERMAL_CLASSES", "DEFAULT_HALVING", "InsulationModel", "ageing_rate", "ageing_increment"]

#: Montsinger's halving interval (K): the life halves for every 10 K.
DEFAULT_HALVING = 10.0

#: IEC 60085 thermal classes (°C).
THERMAL_CLASSES = {"A": 105.0, "E": 120.0, "B": 130.0, "F": 155.0, "H": 180.0, "N": 200.0}


@dataclass(frozen=True)
class InsulationModel:
    """Montsinger's rule (module docstring). ``insulation_class`` is a letter of
    :data:`THERMAL_CLASSES` or a temperature in °C."""

    insulation_class: str | float = "F"
    ambient: float = 40.0
    reference_life_h: float = 20_000.0
    halving: float = DEFAULT_HALVING

    def __post_init__(self) -> None:
        cls = self.insulation_class
        if isinstance(cls, str):
            if cls not in THERMAL_CLASSES:
                raise ValueError(f"insulation_class must be one of {sorted(THERMAL_CLASSES)} or a temperature in °C, "
                                 f"got {cls!r}")
        elif isinstance(cls, bool) or not isinstance(cls, (int, float)) or not np.isfinite(cls):
            raise ValueError(f"insulation_class must be a class letter or a finite temperature (°C), got {cls!r}")
        for name in ("ambient", "reference_life_h", "halving"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if self.reference_life_h <= 0 or self.halving <= 0:
            raise ValueError("reference_life_h and halving must be > 0")

    @property
    def class_temperature(self) -> float:
        """``T_class`` in °C."""
        cls = self.insulation_class
        return THERMAL_CLASSES[cls] if isinstance(cls, str) else float(cls)

    def consumed(self, d: np.ndarray, dt: float) -> float:
        """Fraction of the rated life consumed by the samples ``d_k`` (K above ambient), each held
        for ``dt`` seconds."""
        exponent = (self.ambient + np.asarray(d, dtype=np.float64) - self.class_temperature) / self.halving
        return float(dt * np.sum(np.exp2(exponent)) / (3600.0 * self.reference_life_h))

    def extra_consumed(self, d: np.ndarray, dt: float) -> float:
        """The part of :meth:`consumed` due to the heating ``d`` (above what the same time at
        ambient temperature consumes)."""
        d = np.asarray(d, dtype=np.float64)
        return self.consumed(d, dt) - self.consumed(np.zeros_like(d), dt)

    def aging_hours(self, d: np.ndarray, dt: float) -> float:
        """The same as hours of rated life at the class temperature."""
        return self.consumed(d, dt) * self.reference_life_h

    def fraction_of_ambient_seconds(self, seconds: Any) -> Any:
        """A number of seconds at ambient (``Σ Δa_k`` of :func:`ageing_increment` with this model's
        halving) as a fraction of the rated life: ``seconds · 2^{(T_ambient − T_class)/h} / (3600 L_ref)``."""
        return np.asarray(seconds) * 2.0 ** ((self.ambient - self.class_temperature) / self.halving) / (
            3600.0 * self.reference_life_h)


def ageing_rate(halving: float) -> float:
    """``c = ln 2 / h`` (1/K): ``2^{d/h} = e^{c d}``."""
    return math.log(2.0) / float(halving)


def ageing_increment(d_next: Any, dt: float, halving: float = DEFAULT_HALVING) -> Any:
    """``Δa_k = dt · (2^{d_{k+1}/h} − 1)`` (s at ambient) for the temperature(s) ``d_next`` (K above
    ambient) after each step, computed as ``dt · expm1(c · d)`` with ``c = ln 2 / h``
    (:func:`ageing_rate`), the expression the compiled step evaluates too. Shape of ``d_next`` (a
    float for a float)."""
    if isinstance(d_next, float):
        return dt * math.expm1(ageing_rate(halving) * d_next)
    return dt * np.expm1(ageing_rate(halving) * np.asarray(d_next, dtype=np.float64))
