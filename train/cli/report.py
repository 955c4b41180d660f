"""``ema-degradation report``: RL results across seeds next to the analytic policies
(:mod:`train.report`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import train.report as report_module

from ..errors import UsageError, user_input
from ..evaluation.scenarios import SUITES
from ..io import StagedDir, atomic_write_text, write_json
from ..provenance import command_line, project_version
from ..report import report, to_markdown
from ..rl.agents import agent_files, read_agent_config
from .options import positive_int

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("report", help="RL results across seeds (IQM, bootstrap CI) next to the analytic policies",
                       description=report_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run or agent folders")
    p.add_argument("--out", "-o", default="results/rl", help="output folder (default: %(default)s)")
    p.add_argument("--suite", default="default", choices=SUITES, help="scenario suite (default: %(default)s)")
    p.add_argument("--horizon", type=positive_int, help="cap episodes at N steps (smoke runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: one on a terminal)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    seen: dict[Path, Path] = {}
    for r in args.runs:
        same = seen.setdefault(r.resolve(), r)
        if same is not r:
            raise UsageError(f"runs: {r} is given twice" + ("" if str(same) == str(r) else f" (as {same})"))
    for r in args.runs:
        with user_input("runs"):
            model = agent_files(r).model  # a run or agent folder, or a zoo log folder
            if not model.is_file():
                raise UsageError(f"{r} has no {model.name}")
            read_agent_config(r)
    with StagedDir(args.out, "--out", command="report", inputs=args.runs) as stage:
        rep = report(args.runs, args.suite, args.horizon, progress=sys.stderr.isatty() and not args.no_progress)
        rep["command"] = command_line()
        rep["version"] = project_version()
        write_json(stage.path / "report.json", rep)
        md = to_markdown(rep)
        atomic_write_text(stage.path / "report.md", md + "\n")
        stage.commit()
    print(md)
    return 0
