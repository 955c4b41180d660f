"""``ema-degradation bench``: performance benchmarks (:mod:`train.bench`)."""

from __future__ import annotations

import argparse
from typing import Any

import train.bench as bench_module

from ..bench import BENCHMARKS, run_benchmarks
from ..errors import UsageError
from ..io import check_output_file, write_json
from ..provenance import command_line, project_version
from .options import positive_int

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="performance benchmarks (ratios against baselines timed in the same run)",
                       description=bench_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("which", choices=BENCHMARKS, help="which benchmark to run")
    p.add_argument("--quick", action="store_true", help="fewer steps and repeats (noisier)")
    p.add_argument("--json", metavar="PATH", help="also write the report as JSON to PATH (atomically)")
    p.add_argument("--horizon", type=positive_int, metavar="N",
                   help="bench compare: cap every episode at N steps (smoke runs; the goals are not judged)")
    p.add_argument("--workers", type=positive_int, metavar="N",
                   help="bench compare: compare's --workers (default, as compare's: every core; 1: the rollouts' "
                        "families add up to the rollout phase)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for flag, value in (("--horizon", args.horizon), ("--workers", args.workers)):
        if value is not None and args.which not in ("compare", "all"):
            raise UsageError(f"{flag} applies to bench compare (and all), not to bench {args.which}")
    if args.json is not None:
        check_output_file(args.json, "--json")
    report = {"command": command_line(), "version": project_version(), **run_benchmarks(args.which, quick=args.quick, horizon=args.horizon,
                                                          workers=args.workers)}
    if args.json is not None:
        write_json(args.json, report, indent=2)
        print(f"\nwrote {args.json}")
    return 0
