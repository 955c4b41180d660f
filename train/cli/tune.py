"""``ema-degradation tune``: hyperparameter search with Optuna, pruned on the validation cost,
workers on Ray (:mod:`train.tune`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import train.tune as tune_module

from ..errors import UsageError
from ..io import check_output_path
from ..provenance import command_line
from ..rl.algorithms import ALGOS
from .options import non_negative_int, parse_key_values, positive_int, seed_int

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("tune", help="hyperparameter search (Optuna, pruned on validation cost, workers on Ray)",
                       description=tune_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=ALGOS, required=True, help="algorithm")
    p.add_argument("--trials", type=positive_int, default=20, help="trials in all (default %(default)s)")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel workers (Ray tasks; default 1)")
    p.add_argument("-n", "--timesteps", type=positive_int, metavar="N", help="training timesteps per trial")
    p.add_argument("--n-envs", type=positive_int, metavar="N", help="training environments per trial")
    p.add_argument("--eval-freq", type=non_negative_int, metavar="STEPS",
                   help="validate (and ask the pruner) every STEPS timesteps")
    p.add_argument("--eval-episodes", type=positive_int, metavar="N", help="validation episodes (seeds 20000…)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="env kwargs of the task")
    p.add_argument("--eval-env-kwargs", nargs="+", metavar="KEY:VALUE", help="evaluation env kwargs")
    p.add_argument("--hyperparams", nargs="+", metavar="KEY:VALUE", help="fixed hyperparameters (not searched)")
    p.add_argument("--hyperparams-file", metavar="YML", help="base zoo-format file (default train/hyperparams/<algo>.yml)")
    p.add_argument("--seed", type=seed_int, default=0, help="training and sampler seed (default 0)")
    p.add_argument("--sampler", choices=tune_module.SAMPLERS, default="tpe", help="Optuna sampler (default tpe)")
    p.add_argument("--pruner", choices=tune_module.PRUNERS, default="median", help="Optuna pruner (default median)")
    p.add_argument("--study-name", help="study name in the storage (default: the algorithm)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch/BLAS threads per worker (default 1)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="DIR", help="search folder (study, trials, best.yml)")
    p.add_argument("--address", metavar="ADDR", help="Ray cluster to join; default: a local Ray in this process")
    p.add_argument("--num-cpus", type=positive_int, metavar="N", help="CPUs of the local Ray (default: all)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..tune import TuneSpec, run_tune

    check_output_path(args.out, "--out")
    if args.hyperparams_file is not None and not Path(args.hyperparams_file).is_file():
        raise UsageError(f"--hyperparams-file: {args.hyperparams_file} does not exist")
    spec = TuneSpec(
        algo=args.algo, trials=args.trials, env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
        eval_env_kwargs=parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs"),
        hyperparams=parse_key_values(args.hyperparams, "--hyperparams"), timesteps=args.timesteps,
        n_envs=args.n_envs, eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, seed=args.seed,
        sampler=args.sampler, pruner=args.pruner, hyperparams_file=args.hyperparams_file,
        study_name=args.study_name, threads=args.threads)
    run_tune(spec, args.out, workers=args.workers, address=args.address, num_cpus=args.num_cpus,
             command=command_line())
    return 0
