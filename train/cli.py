"""The ``ema-degradation`` console script.

Subcommands (each in its own module, which adds its parser through ``register``):

- ``evaluate``  run policies on the evaluation suite (:mod:`train.evaluation`)
- ``train``     train a Stable-Baselines3 agent (:mod:`train.rl`)
- ``compare``   the main job: analytic policies and shipped agents, side by side (:mod:`train.compare`)
- ``reproduce`` the paper's Fig. 2 and Fig. 3 (:mod:`train.reproduce`)
- ``bench``     performance benchmarks (:mod:`train.bench`)
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["main", "build_parser", "CLIError"]

_COMMANDS = (
    ("evaluate", "train.evaluation"),
    ("train", "train.rl"),
    ("compare", "train.compare"),
    ("reproduce", "train.reproduce"),
    ("bench", "train.bench"),
)


class CLIError(Exception):
    """A bad flag or value: printed as ``ema-degradation: error: …`` with exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ema-degradation",
        description=(
            "Degradation-tolerant control of an electro-mechanical actuator: how do the "
            "paper's LQR/LQT, a classical tracker and RL agents trade tracking against winding wear?"
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for _name, module in _COMMANDS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:  # a subcommand not built yet
            if exc.name != module:
                raise
            continue
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CLIError as exc:
        parser.exit(2, f"ema-degradation {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
