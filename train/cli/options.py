"""Flag types and shared flags of the command line, and the one ``key:value`` parser."""

from __future__ import annotations

import argparse
import ast
import re
from collections.abc import Sequence
from typing import Any

from ..errors import UsageError

__all__ = ["positive_int", "non_negative_int", "seed_int", "parse_value", "parse_key_values",
           "add_evaluation_flags", "OnceList", "accept_negative_numbers"]


class OnceList(argparse.Action):
    """The action of a ``nargs="+"`` flag that may be given once, each value once: ``--q1 1e8
    --q1 1e9`` would otherwise keep the last list silently, ``--policy exact exact`` would be
    reported later, under another flag."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        """Store ``values``.

        Raises:
            argparse.ArgumentError: the flag is given a second time, or a value twice.
        """
        if getattr(namespace, self.dest, None) is not self.default:
            raise argparse.ArgumentError(self, f"given twice; give all its values after one {option_string}")
        seen: list[Any] = []
        for v in values:
            if v in seen:
                raise argparse.ArgumentError(self, f"{v!r} is given twice")
            seen.append(v)
        setattr(namespace, self.dest, list(values))


#: Negative numbers as argparse sees them (``-1``, ``-.5``) and those it does not: an exponent
#: (``-1e8``), ``-inf``, ``-nan``; so that ``--q1 -1e8`` is a value the flag's type refuses, not a flag.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def accept_negative_numbers(p: argparse.ArgumentParser) -> None:
    """Make ``p`` read ``-1e8`` (and ``-inf``) as a value, as it reads ``-1`` (``p`` has no flag
    that looks like a negative number)."""
    p._negative_number_matcher = _NEGATIVE_NUMBER  # type: ignore[attr-defined]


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
    p.add_argument("--scenarios", nargs="+", metavar="NAME", action=OnceList,
                   help="only these scenarios or groups (e.g. fig2 heldout_sine_00)")
    p.add_argument("--horizon", type=positive_int, metavar="N", help="cap every episode at N steps (smoke runs)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", action=OnceList,
                   help="environment overrides for every scenario, e.g. thermal_model:abs")
    p.add_argument("--per-scenario", action="store_true",
                   help="also print the full table, one row per policy and scenario (always in results.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def load_agents(folders: Sequence[str]) -> list[Any]:
    """The agents of ``folders`` loaded (:func:`train.rl.agents.load_agent`; torch is imported only
    when there is one).

    Raises:
        ValueError: a folder that cannot be loaded (:class:`train.rl.agents.AgentLoadError`).
    """
    if not folders:
        return []
    from ..rl.agents import load_agent

    return [load_agent(f) for f in folders]
