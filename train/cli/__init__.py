"""The ``ema-degradation`` console script: subcommands only, and one error boundary.

Subcommands (each a module here that adds its parser and calls the library):

- ``evaluate``  run policies on the evaluation suite (:mod:`train.evaluation`)
- ``compare``   the main job: analytic policies and shipped agents, side by side (:mod:`train.compare`)
- ``pareto``    the trade-off over ``Q1``, the optimum's curve as the front (:mod:`train.pareto`)
- ``reproduce`` the paper's Fig. 2 and Fig. 3 and a check of its claims (:mod:`train.reproduce`)
- ``train``     train a Stable-Baselines3 agent (:mod:`train.rl`)
- ``report``    RL results across seeds next to the analytic policies (:mod:`train.report`)
- ``sweep``     a grid of training runs as Ray tasks, resumable (:mod:`train.sweep`)
- ``tune``      hyperparameter search with Optuna, pruned on validation cost (:mod:`train.tune`)
- ``bench``     performance benchmarks (:mod:`train.bench`)
- ``optima``    the shipped table of certified optima ``J*`` of the fixed suites: build, check

The boundary (:func:`main`): a user's mistake (a :class:`train.errors.UsageError`, argparse's
errors included) prints one line, ``ema-degradation <subcommand>: error: <message>``, and exits
with status 2; ``--debug`` shows its traceback too. Any other exception is a bug: its traceback is
shown, with a line asking to report it. Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from typing import Any

from ..errors import UsageError
from ..provenance import invocation, project_version
from . import bench, compare, evaluate, optima, pareto, report, reproduce, sweep, tune
from . import train as train_cmd

__all__ = ["main", "build_parser", "Parser"]

_COMMANDS = (evaluate, compare, pareto, reproduce, train_cmd, report, sweep, tune, bench, optima)
BUG_REPORT = "This is a bug in ema-degradation, not in how it was called: please report it with the command above."


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are :class:`UsageError` (printed by the boundary)."""

    def error(self, message: str) -> Any:  # type: ignore[override]
        exc = UsageError(message)
        exc.prog = self.prog  # type: ignore[attr-defined]
        raise exc


def build_parser() -> Parser:
    parser = Parser(
        prog="ema-degradation",
        description=(
            "Degradation-tolerant control of an electro-mechanical actuator: how do the "
            "paper's LQR/LQT, a classical tracker and RL agents trade tracking against winding wear?"
        ),
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of user errors too")
    parser.add_argument("--version", action="version", version=f"ema-degradation {project_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for module in _COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line (``argv`` default: ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    typed = tuple(argv)  # recorded as the command in results files (train.provenance.command_line)
    debug = "--debug" in argv  # accepted anywhere on the line
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"{getattr(exc, 'prog', 'ema-degradation')}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    prog = f"ema-degradation {args.command}"
    try:
        with invocation(typed):
            return int(args.func(args) or 0)
    except UsageError as exc:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - the boundary: a bug keeps its traceback
        traceback.print_exc()
        print(f"{prog}: {BUG_REPORT}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
