"""The one set of argument validators of ``EMADegradation-v0`` (docs/model.md §5).

Every check of a keyword argument in :mod:`ema_env` goes through these functions, so that the same
kind of mistake gets the same message everywhere: the argument's name, what was given and what is
accepted. Each raises ``ValueError`` (``TypeError`` is reserved for unknown keyword names).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "REAL_TYPES",
    "INT_TYPES",
    "is_real",
    "real",
    "finite_real",
    "positive_real",
    "non_negative_real",
    "integer",
    "boolean",
    "choice",
    "mapping",
    "available_memory",
    "memory",
    "reference_samples",
    "not_text",
    "MAX_WEIGHT",
    "weight_bound",
]

#: Types accepted as a real number: Python and numpy floats and integers (not bool, not complex).
REAL_TYPES = (int, float, np.integer, np.floating)
#: Types accepted as an integer.
INT_TYPES = (int, np.integer)


#: The largest entry of a cost weight (``Q``, ``R``, ``Q1``, ``S_N``, ``P_N``, the ``q1_range``). Above
#: it the arithmetic of the cost stops being trustworthy: the degradation term ``Q1·ΣΔd²`` swamps the
#: rest of ``J``, so ``J − J_degradation`` (the tracking and input cost of the Pareto front) keeps
#: fewer digits (a policy that ignores ``Q1`` loses ``log10(3e-7·Q1)`` of float64's 16: 10 remain at
#: 1e12, none at 1e23), and the certified optimum's QP agrees with the exact LQT to 5e-12 at 1e12
#: but on some episodes only to 3e-7 at 1e14. At 1e308 the reward is −inf.
MAX_WEIGHT = 1e12


def not_text(name: str, value: Any, what: str) -> None:
    """``ValueError`` naming ``name`` if ``value`` is a string or holds one (``"1e8"`` is not a
    number, though numpy would convert it)."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be {what}, got the string {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged: the caller's conversion reports it
        return
    if arr.dtype.kind in "US" or (arr.dtype.kind == "O" and any(isinstance(v, (str, bytes)) for v in arr.ravel())):
        raise ValueError(f"{name} must be {what}, got strings {value!r}")


def weight_bound(name: str, arr: np.ndarray, given: Any) -> None:
    """``ValueError`` naming ``name`` if an entry of the weight ``arr`` exceeds :data:`MAX_WEIGHT` in
    magnitude (``given``: the value as the user wrote it)."""
    if arr.size and float(np.max(np.abs(arr))) > MAX_WEIGHT:
        raise ValueError(
            f"{name} must have entries of at most {MAX_WEIGHT:g}, got {given!r} (beyond it float64 cannot keep the "
            "tracking and input part of the cost apart from the weighted terms)"
        )


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real scalar (a bool or a complex number is not)."""
    return isinstance(value, REAL_TYPES) and not isinstance(value, (bool, np.bool_))


def real(name: str, value: Any, what: str = "a real number") -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a real scalar."""
    if not is_real(value):
        raise ValueError(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    return float(value)


def finite_real(name: str, value: Any) -> float:
    """A finite real number."""
    v = real(name, value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def positive_real(name: str, value: Any, unit: str = "") -> float:
    """A finite real number > 0 (``unit`` is named in the message, e.g. ``"s"``)."""
    what = "a positive finite number" + (f" of {unit}" if unit else "")
    v = real(name, value, what)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return v


def non_negative_real(name: str, value: Any) -> float:
    """A finite real number ≥ 0."""
    v = real(name, value, "a finite number >= 0")
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def integer(name: str, value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (not a bool, not a float such as ``10.0``) in ``[minimum, maximum]``."""
    bounds = ""
    if minimum is not None and maximum is not None:
        bounds = f" in [{minimum}, {maximum}]"
    elif minimum is not None:
        bounds = f" >= {minimum}"
    elif maximum is not None:
        bounds = f" <= {maximum}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, INT_TYPES):
        raise ValueError(f"{name} must be an integer{bounds}, got {value!r}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise ValueError(f"{name} must be an integer{bounds}, got {value!r}")
    return v


def boolean(name: str, value: Any) -> bool:
    """``True`` or ``False`` (Python or numpy bool; not 0/1, not a string)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, accepted: Sequence[Any]) -> Any:
    """One of ``accepted`` (compared with ``==``; strings are matched exactly, case included)."""
    try:
        ok = any(type(value) is type(a) and value == a for a in accepted)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be one of {tuple(accepted)}, got {value!r}")
    return value


def mapping(name: str, value: Any, accepted: Sequence[str] | None = None) -> dict[str, Any]:
    """A dict (``None`` gives ``{}``) whose keys are among ``accepted`` (if given)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a dict, got {type(value).__name__}")
    if accepted is not None:
        unknown = sorted(set(value) - set(accepted), key=str)
        if unknown:
            raise ValueError(f"{name} {unknown} not accepted; accepted: {sorted(accepted)}")
    return dict(value)


def reference_samples(name: str, value: Any, needed: int, accepted: str = "an array of numbers") -> np.ndarray:
    """A user reference as float64 samples ``(L,)`` (a ``(L, 1)`` column accepted), real, finite,
    with at least ``needed`` samples (``episode_steps + 1``); ``accepted`` names what else the
    argument could have been, for the message of a value that is not numbers."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got complex values")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {accepted}, got {type(value).__name__}") from None
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{name} must have shape (L,) or (L, 1), got {np.shape(value)}")
    if arr.size < needed:
        raise ValueError(f"{name} is too short: {arr.size} samples, episode_steps + 1 = {needed} needed")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def available_memory() -> int:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``; else physical)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 2**62


#: A request may use at most this fraction of the available memory (the rest of the process —
#: controllers' gains, trajectories, an agent — needs room too).
MEMORY_FRACTION = 0.5


def memory(name: str, value: Any, nbytes: int, what: str) -> None:
    """``ValueError`` naming ``name`` if ``nbytes`` (for ``what``) exceeds
    :data:`MEMORY_FRACTION` of :func:`available_memory`."""
    limit = int(MEMORY_FRACTION * available_memory())
    if nbytes > limit:
        raise ValueError(
            f"{name}={value!r} needs {_human(nbytes)} for {what}, more than this machine can give "
            f"({_human(limit)}: half of the {_human(available_memory())} available); choose a smaller {name}"
        )


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} TiB"  # pragma: no cover
