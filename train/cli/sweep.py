"""``ema-degradation sweep``: a grid of training runs as Ray tasks, resumable, aggregated with
``train.report`` (:mod:`train.sweep`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import train.sweep as sweep_module

from ..errors import UsageError
from ..evaluation.scenarios import SUITES
from ..io import check_output_path
from ..provenance import command_line
from ..rl.algorithms import ALGOS
from .options import non_negative_int, parse_key_values, positive_int, seed_int

__all__ = ["register", "run"]


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="a grid of training runs (algorithms × seeds × env kwargs) as Ray tasks",
                       description=sweep_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", nargs="+", choices=ALGOS, required=True, metavar="ALGO",
                   help=f"algorithms ({', '.join(ALGOS)})")
    p.add_argument("--seeds", nargs="+", type=seed_int, default=[0], metavar="S", help="seeds (default: 0)")
    p.add_argument("--grid", nargs="+", metavar="KEY:V1,V2",
                   help="env kwargs to sweep, e.g. thermal_model:linear,abs 'q1_range:(1e2,1e10),(1e8,1e8)'")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="env kwargs of every run")
    p.add_argument("--eval-env-kwargs", nargs="+", metavar="KEY:VALUE", help="evaluation env kwargs of every run")
    p.add_argument("--hyperparams", nargs="+", metavar="KEY:VALUE", help="hyperparameter overrides of every run")
    p.add_argument("--hyperparams-dir", metavar="DIR",
                   help="folder of <algo>.yml hyperparameter files (default train/hyperparams)")
    p.add_argument("-n", "--timesteps", type=positive_int, metavar="N", help="training timesteps of every run")
    p.add_argument("--n-envs", type=positive_int, metavar="N", help="training environments per run")
    p.add_argument("--eval-freq", type=non_negative_int, metavar="STEPS", help="validation every STEPS timesteps")
    p.add_argument("--eval-episodes", type=positive_int, metavar="N", help="validation episodes")
    p.add_argument("--test-episodes", type=non_negative_int, metavar="N", help="held-out test episodes")
    p.add_argument("--checkpoint-freq", type=non_negative_int, metavar="STEPS", help="checkpoint every STEPS")
    p.add_argument("--keep-checkpoints", type=non_negative_int, metavar="K", help="keep the K latest checkpoints")
    p.add_argument("--threads", type=positive_int, default=1, help="torch/BLAS threads per run (default 1)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="DIR", help="sweep folder")
    p.add_argument("--address", metavar="ADDR",
                   help="Ray cluster to join (e.g. auto, ray://head:10001); default: a local Ray in this process")
    p.add_argument("--num-cpus", type=positive_int, metavar="N", help="CPUs of the local Ray (default: all)")
    p.add_argument("--cpus-per-run", type=_positive_float, default=1.0, metavar="C",
                   help="Ray CPUs each run reserves (default 1)")
    p.add_argument("--report-suite", default="default", choices=SUITES,
                   help="suite of the aggregated report (default: %(default)s)")
    p.add_argument("--report-horizon", type=positive_int, metavar="N", help="cap the report's episodes at N steps")
    p.add_argument("--no-report", action="store_true", help="do not aggregate the runs with train.report")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from ..sweep import SweepFailed, SweepSpec, parse_grid, run_sweep

    check_output_path(args.out, "--out")
    if args.hyperparams_dir is not None:
        folder = Path(args.hyperparams_dir)
        missing = [a for a in args.algo if not (folder / f"{a}.yml").is_file()]
        if missing:
            raise UsageError(f"--hyperparams-dir: {folder} has no {', '.join(m + '.yml' for m in missing)}")
    spec = SweepSpec(
        algos=list(args.algo), seeds=list(args.seeds), grid=parse_grid(args.grid),
        env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
        eval_env_kwargs=parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs"),
        hyperparams=parse_key_values(args.hyperparams, "--hyperparams"), timesteps=args.timesteps,
        n_envs=args.n_envs, eval_freq=args.eval_freq, eval_episodes=args.eval_episodes,
        test_episodes=args.test_episodes, checkpoint_freq=args.checkpoint_freq,
        keep_checkpoints=args.keep_checkpoints, hyperparams_dir=args.hyperparams_dir, threads=args.threads)
    try:
        rec = run_sweep(spec, args.out, address=args.address, num_cpus=args.num_cpus,
                        cpus_per_run=args.cpus_per_run, report_suite=None if args.no_report else args.report_suite,
                        report_horizon=args.report_horizon, command=command_line())
    except SweepFailed as exc:  # not the caller's mistake, not a bug of ours: the runs' logs say why
        print(f"ema-degradation sweep: {exc}", file=sys.stderr)
        return 1
    if "report" in rec:
        print((args.out / "report" / "report.md").read_text())
    return 0
