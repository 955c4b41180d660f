"""Reference trajectories ``r_k`` for the tracking task (load position θ_l, rad).

Each generator returns ``n`` samples ``r_0 … r_{n−1}`` at sample time ``dt``; its parameters
come from ``reference_kwargs`` (times in seconds, positions in rad):

=================  ==========================================================================
name               parameters (defaults)
=================  ==========================================================================
``constant``       ``value`` (1.0)
``step``           ``before`` (0.0), ``after`` (1.0), ``t_step`` (1.0 s)
``square``         ``amplitude`` (1.0), ``period`` (10.0 s), ``offset`` (0.0): starts high
``sine``           ``amplitude`` (1.0), ``period`` (10.0 s), ``phase`` (0.0 rad), ``offset`` (0.0)
``random_steps``   ``low`` (−1.0), ``high`` (1.0), ``min_dwell`` (2.0 s), ``max_dwell`` (8.0 s):
                   piecewise-constant levels drawn uniformly in ``[low, high]``, each held for a
                   whole number of samples drawn uniformly in ``[min_dwell, max_dwell]``, from
                   the environment's ``np_random`` (so ``reset(seed=…)`` fixes it)
an array           the user's samples, shape (L,) or (L, 1), L ≥ ``episode_steps + 1``
=================  ==========================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .validate import finite_real

__all__ = ["REFERENCE_DEFAULTS", "REFERENCE_NAMES", "check_reference_kwargs", "generate_reference", "reference_peak"]

REFERENCE_DEFAULTS: dict[str, dict[str, float]] = {
    "constant": {"value": 1.0},
    "step": {"before": 0.0, "after": 1.0, "t_step": 1.0},
    "square": {"amplitude": 1.0, "period": 10.0, "offset": 0.0},
    "sine": {"amplitude": 1.0, "period": 10.0, "phase": 0.0, "offset": 0.0},
    "random_steps": {"low": -1.0, "high": 1.0, "min_dwell": 2.0, "max_dwell": 8.0},
}
REFERENCE_NAMES = tuple(REFERENCE_DEFAULTS)


def check_reference_kwargs(name: str, kwargs: dict[str, Any] | None, dt: float) -> dict[str, float]:
    """Merge ``kwargs`` into the defaults of generator ``name`` and validate them.

    Raises:
        ValueError: unknown generator, unknown or non-finite parameter, non-positive period or
            dwell, ``low > high``, ``min_dwell > max_dwell`` or a dwell shorter than ``dt``.
    """
    if name not in REFERENCE_DEFAULTS:
        raise ValueError(f"reference must be one of {REFERENCE_NAMES} or an array, got {name!r}")
    out = dict(REFERENCE_DEFAULTS[name])
    if kwargs is None:
        kwargs = {}
    if not isinstance(kwargs, dict):
        raise ValueError(f"reference_kwargs must be a dict, got {type(kwargs).__name__}")
    unknown = set(kwargs) - set(out)
    if unknown:
        raise ValueError(
            f"reference_kwargs {sorted(unknown)} not accepted by reference={name!r}; "
            f"accepted: {sorted(out)}"
        )
    for key, value in kwargs.items():
        out[key] = finite_real(f"reference_kwargs[{key!r}]", value)
    if name in ("square", "sine") and out["period"] <= 0:
        raise ValueError(f"reference_kwargs['period'] must be > 0 s, got {out['period']}")
    if name == "random_steps":
        if out["low"] > out["high"]:
            raise ValueError(
                f"reference_kwargs 'low' ({out['low']}) must be <= 'high' ({out['high']})"
            )
        if out["min_dwell"] < dt:
            raise ValueError(
                f"reference_kwargs['min_dwell'] must be >= dt = {dt} s, got {out['min_dwell']}"
            )
        if out["min_dwell"] > out["max_dwell"]:
            raise ValueError(
                f"reference_kwargs 'min_dwell' ({out['min_dwell']}) must be <= 'max_dwell' "
                f"({out['max_dwell']})"
            )
    return out


def reference_peak(name: str, kwargs: dict[str, float]) -> float:
    """The largest ``|r_k|`` generator ``name`` can produce with (validated) ``kwargs``."""
    if name == "constant":
        return abs(kwargs["value"])
    if name == "step":
        return max(abs(kwargs["before"]), abs(kwargs["after"]))
    if name in ("square", "sine"):
        return abs(kwargs["offset"]) + abs(kwargs["amplitude"])
    return max(abs(kwargs["low"]), abs(kwargs["high"]))


def _constant(n: int, dt: float, rng: np.random.Generator, value: float) -> np.ndarray:
    return np.full(n, value)


def _step(n, dt, rng, before: float, after: float, t_step: float) -> np.ndarray:
    t = np.arange(n) * dt
    return np.where(t >= t_step - 1e-9 * dt, after, before)


def _square(n, dt, rng, amplitude: float, period: float, offset: float) -> np.ndarray:
    t = np.arange(n) * dt
    phase = np.mod(t / period + 1e-12, 1.0)
    return offset + np.where(phase < 0.5, amplitude, -amplitude)


def _sine(n, dt, rng, amplitude: float, period: float, phase: float, offset: float) -> np.ndarray:
    t = np.arange(n) * dt
    return offset + amplitude * np.sin(2.0 * np.pi * t / period + phase)


def _random_steps(n, dt, rng, low: float, high: float, min_dwell: float, max_dwell: float):
    lo = max(1, int(round(min_dwell / dt)))
    hi = max(lo, int(round(max_dwell / dt)))
    # Enough segments for the worst case, drawn in one call each so the stream is fixed.
    n_seg = n // lo + 1
    dwell = rng.integers(lo, hi + 1, size=n_seg)
    levels = rng.uniform(low, high, size=n_seg)
    # sample k lies in the first segment whose end exceeds k (np.repeat(levels, dwell)[:n] without
    # allocating all of the last segments: a dwell of 5 s at dt = 1e-9 is 5e9 samples)
    return levels[np.searchsorted(np.cumsum(dwell), np.arange(n), side="right")]


_GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "constant": _constant,
    "step": _step,
    "square": _square,
    "sine": _sine,
    "random_steps": _random_steps,
}


def generate_reference(
    name: str, n: int, dt: float, rng: np.random.Generator, kwargs: dict[str, float]
) -> np.ndarray:
    """``n`` samples of generator ``name`` with validated ``kwargs`` (float64, shape (n,))."""
    return np.asarray(_GENERATORS[name](n, dt, rng, **kwargs), dtype=np.float64)
