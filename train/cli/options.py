"""Flag types and shared flags of the command line, and the one ``key:value`` parser."""

from __future__ import annotations

import argparse
import ast
from collections.abc import Sequence
from typing import Any

from ..errors import UsageError

__all__ = ["positive_int", "non_negative_int", "seed_int", "parse_value", "parse_key_values",
           "add_evaluation_flags"]


def _whole_number(text: str, minimum: int, accepted: str) -> int:
    """``text`` as an integer ≥ ``minimum``; written as a float it must be whole (``1e5``)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}") from None
    if not v.is_integer() or v < minimum:
        raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}")
    return int(v)


def positive_int(text: str) -> int:
    """An integer ≥ 1 (``1e5`` is accepted as 100000)."""
    return _whole_number(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """An integer ≥ 0."""
    return _whole_number(text, 0, "an integer >= 0")


def seed_int(text: str) -> int:
    """A seed in ``[0, 2**31)``."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**31), got {text!r}") from None
    if not 0 <= v < 2**31:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**31), got {text!r}")
    return v


def parse_value(text: str) -> Any:
    """``ast.literal_eval(text)``; text that is not a Python literal stays a string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def parse_key_values(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """``["a:1", "b=[2, 3]"]`` → ``{"a": 1, "b": [2, 3]}`` (rl-baselines3-zoo's ``StoreDict``): the
    key up to the first ``:`` or ``=``, the value a Python literal (a bare word stays a string).

    Raises:
        UsageError: naming ``flag``, for an item without a separator, a key that is not a name,
            an empty value or a key given twice.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        cuts = [i for i in (item.find(":"), item.find("=")) if i >= 0]
        if not cuts:
            raise UsageError(f"{flag}: expected key:value (or key=value), got {item!r}")
        cut = min(cuts)
        key, value = item[:cut].strip(), item[cut + 1 :].strip()
        if not key.isidentifier():
            raise UsageError(f"{flag}: {key!r} in {item!r} is not a valid name")
        if value == "":
            raise UsageError(f"{flag}: no value for {key!r} in {item!r}")
        if key in out:
            raise UsageError(f"{flag}: {key!r} is given twice")
        out[key] = parse_value(value)
    return out


def add_evaluation_flags(p: argparse.ArgumentParser, suite_help: str = "scenario suite (default: %(default)s)") -> None:
    """``--suite``, ``--scenarios``, ``--horizon``, ``--env-kwargs``, ``--per-scenario``, ``--no-progress``."""
    from ..evaluation.scenarios import SUITES

    p.add_argument("--suite", default="default", choices=SUITES, help=suite_help)
    p.add_argument("--scenarios", nargs="+", metavar="NAME",
                   help="only these scenarios or groups (e.g. fig2 heldout_sine_00)")
    p.add_argument("--horizon", type=positive_int, metavar="N", help="cap every episode at N steps (smoke runs)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE",
                   help="environment overrides for every scenario, e.g. thermal_model:abs")
    p.add_argument("--per-scenario", action="store_true",
                   help="also print the full table, one row per policy and scenario (always in results.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
