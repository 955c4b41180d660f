"""``ema-degradation reproduce --figure 2|3``: the paper's figures and a check of its claims
(:mod:`train.reproduce`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import train.reproduce as reproduce_module

from ..errors import UsageError
from ..evaluation.protocol import scenario_configs
from ..io import check_output_dir, write_json
from ..provenance import command_line, project_version
from ..reproduce import METHODS, check_claims, claim_metrics, plot_figure, reproduce
from .options import positive_int

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="the paper's Fig. 2 / Fig. 3 and a check of its claims",
                       description=reproduce_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--figure", type=int, choices=(2, 3), required=True, help="which figure")
    p.add_argument("--method", nargs="+", choices=METHODS, default=["paper", "exact"],
                   help="controllers to plot (default: paper exact)")
    p.add_argument("--out", "-o", default="results/reproduce", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--horizon", type=positive_int, metavar="N", help="shorter horizon than the paper's (smoke runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.horizon is not None and args.horizon < 10:
        raise UsageError(f"--horizon must be >= 10 steps, got {args.horizon}")
    dup = sorted({m for m in args.method if args.method.count(m) > 1})
    if dup:
        raise UsageError(f"--method: {', '.join(dup)} given more than once")
    out = check_output_dir(args.out)
    t0 = time.perf_counter()
    scen, _, runs = reproduce(args.figure, args.method, args.horizon, progress=not args.no_progress)
    dt = scenario_configs(scen[:1])[0].model.dt
    png = plot_figure(out / f"fig{args.figure}.png", args.figure, scen, runs)
    report: dict[str, Any] = {"command": command_line(), "version": project_version(), "scenarios": [s.as_dict() for s in scen], "claims": {}}
    for m in args.method:
        report["claims"][m] = check_claims({q1: claim_metrics(ep, args.figure, dt) for q1, ep in runs[m].items()})
    claims_path = Path(out) / f"fig{args.figure}_claims.json"
    write_json(claims_path, report)
    print(f"Fig. {args.figure}: wrote {png} and {claims_path}")
    for m, claims in report["claims"].items():
        print(f"\n{m} LQT — the paper's claims (§4.3), Q1 = 1e2 → 1e8 → 1e9:")
        for c in claims.values():
            vals = " → ".join(f"{v:.4g}" for v in c["values"].values())
            print(f"  {'HOLDS ' if c['holds'] else 'FAILS '} {c['claim']:42s} {vals}")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0
