"""``ema-degradation train``: train a Stable-Baselines3 agent on ``EMADegradation-v0``::

    ema-degradation train --algo sac                      # hyperparameters of train/hyperparams/sac.yml
    ema-degradation train --algo sac -n 50000 --seed 3 --env-kwargs preview_steps:20 action_limit:10.0 \\
        --hyperparams gamma:0.995 "policy_kwargs:dict(net_arch=[256, 256])" -o runs/sac_try
    ema-degradation train --resume -o runs/sac_try        # continue a killed run

Hyperparameters: ``train/hyperparams/<algo>.yml`` (rl-baselines3-zoo format,
:mod:`train.rl.hyperparams`); ``--hyperparams key:value`` and ``--env-kwargs key:value`` (also
``key=value``; values through ``ast.literal_eval``, a bare word stays a string) override them.
The run folder and its files: :mod:`train.rl.trainer`.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import shutil
from pathlib import Path
from typing import Any

from ema_env import ENV_ID

from ..errors import UsageError
from ..io import check_output_dir, check_output_path
from ..provenance import command_line
from ..rl.algorithms import ALGOS
from ..rl.run_config import (
    DEFAULT_CHECKPOINT_FREQ,
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_FREQ,
    DEFAULT_TEST_EPISODES,
    TEST_SEED,
    resolve_config,
    trained_timesteps,
)
from .options import non_negative_int, parse_key_values, positive_int, seed_int

__all__ = ["register", "run"]

#: Flags whose value is part of a run's configuration: not accepted with --resume.
_CONFIG_FLAGS = {
    "seed": "--seed", "env_kwargs": "--env-kwargs", "eval_env_kwargs": "--eval-env-kwargs",
    "hyperparams": "--hyperparams", "n_envs": "--n-envs", "eval_freq": "--eval-freq",
    "eval_episodes": "--eval-episodes", "checkpoint_freq": "--checkpoint-freq",
    "test_episodes": "--test-episodes", "keep_checkpoints": "--keep-checkpoints",
    "hyperparams_file": "--hyperparams-file",
}


def register(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help=f"train an agent on EMADegradation-v0 (--algo {', '.join(ALGOS)})",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "Hyperparameters come from train/hyperparams/<algo>.yml (zoo format); flags override them. "
            "Values of key:value flags are Python literals (ast.literal_eval); a bare word is a string. "
            "Resume a killed run with: ema-degradation train --resume -o RUN_DIR"
        ),
    )
    p.add_argument("--algo", choices=ALGOS, help="algorithm (required unless --resume)")
    p.add_argument("-n", "--timesteps", type=positive_int, metavar="N",
                   help="total training timesteps (default: n_timesteps of the YAML file)")
    p.add_argument("--seed", type=seed_int, help="random seed (default 0)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="env kwargs, e.g. preview_steps:20")
    p.add_argument("--eval-env-kwargs", nargs="+", metavar="KEY:VALUE",
                   help="env kwargs of the evaluation env, over the training ones (e.g. episode_steps:3000)")
    p.add_argument("--hyperparams", nargs="+", metavar="KEY:VALUE",
                   help="hyperparameter overrides, e.g. gamma:0.995 learning_rate:lin_3e-4")
    p.add_argument("--hyperparams-file", metavar="YML", help="zoo-format YAML file (default train/hyperparams/<algo>.yml)")
    p.add_argument("--n-envs", type=positive_int, metavar="N", help="number of training environments")
    p.add_argument("-o", "--output", metavar="DIR", help="run folder (default runs/<algo>_<seed>_<timestamp>)")
    p.add_argument("--eval-freq", type=non_negative_int, metavar="STEPS",
                   help=f"evaluate every STEPS timesteps, 0: only at the end (default {DEFAULT_EVAL_FREQ})")
    p.add_argument("--eval-episodes", type=positive_int, metavar="N",
                   help=f"validation episodes per evaluation (default {DEFAULT_EVAL_EPISODES})")
    p.add_argument("--test-episodes", type=non_negative_int, metavar="N",
                   help=f"held-out test episodes (seeds {TEST_SEED}…) at the end, 0: none "
                        f"(default {DEFAULT_TEST_EPISODES})")
    p.add_argument("--checkpoint-freq", type=non_negative_int, metavar="STEPS",
                   help=f"checkpoint every STEPS timesteps, 0: only at the end (default {DEFAULT_CHECKPOINT_FREQ})")
    p.add_argument("--keep-checkpoints", type=non_negative_int, metavar="K",
                   help="keep only the K latest model checkpoints (default 0: all)")
    p.add_argument("--tensorboard", metavar="DIR", help="TensorBoard log folder (needs tensorboard)")
    p.add_argument("--resume", action="store_true", help="continue the run in --output from its latest checkpoint")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=False,
                   help="show SB3's progress bar")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1)")
    p.add_argument("--verbose", type=int, choices=(0, 1, 2), default=1, help="SB3 verbosity (default 1)")
    p.set_defaults(func=run)


def _default_output(algo: str, seed: int) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path("runs") / f"{algo}_{seed}_{stamp}"
    i = 1
    while out.exists():
        out = Path("runs") / f"{algo}_{seed}_{stamp}_{i}"
        i += 1
    return out


def _check_tensorboard(folder: str | None) -> None:
    if folder and importlib.util.find_spec("tensorboard") is None:
        raise UsageError("--tensorboard needs the 'tensorboard' package, which is not installed "
                         "(pip install tensorboard)")


def _check_device(device: str) -> None:
    """Refuse a ``--device`` torch cannot parse, other than auto/cpu/cuda[:N], or a CUDA device this
    machine does not have (SB3 would silently train on the CPU), before any folder is made."""
    import torch

    accepted = "accepted: auto, cpu, cuda, cuda:N"
    if device == "auto":
        return
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise UsageError(f"--device: {device!r} is not a torch device ({accepted})") from None
    if dev.type not in ("cpu", "cuda"):
        raise UsageError(f"--device: {device!r} is not supported ({accepted})")
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise UsageError(f"--device: {device!r} asked for, but this machine has no CUDA device (use cpu or auto)")
        if dev.index is not None and dev.index >= count:
            raise UsageError(f"--device: {device!r} asked for, but this machine has {count} CUDA device(s) "
                             f"(cuda:0 … cuda:{count - 1})")


def run(args: argparse.Namespace) -> int:
    from ..rl.trainer import resume_run, start_run  # heavy (torch): only when training

    _check_device(args.device)
    common = dict(device=args.device, threads=args.threads, tensorboard=args.tensorboard, progress=args.progress,
                  verbose=args.verbose, command=command_line())
    if args.resume:
        if not args.output:
            raise UsageError("--resume needs -o/--output RUN_DIR")
        given = [flag for name, flag in _CONFIG_FLAGS.items() if getattr(args, name) is not None]
        if given:
            raise UsageError(f"--resume continues the run as configured in {Path(args.output) / 'config.yml'}; "
                             f"{', '.join(given)} cannot be changed (only -n/--timesteps, --progress, --device, "
                             "--threads, --tensorboard)")
        _check_tensorboard(args.tensorboard)
        print(f"resuming {args.output}", flush=True)
        resume_run(args.output, timesteps=args.timesteps, algo=args.algo, **common)
        return 0
    cfg = resolve_config(
        args.algo,
        hyperparams_file=args.hyperparams_file,
        hyperparams=parse_key_values(args.hyperparams, "--hyperparams"),
        env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
        eval_env_kwargs=parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs"),
        timesteps=args.timesteps, seed=args.seed, n_envs=args.n_envs, eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes, test_episodes=args.test_episodes, checkpoint_freq=args.checkpoint_freq,
        keep_checkpoints=args.keep_checkpoints,
    )
    _check_tensorboard(args.tensorboard)
    run_dir = (check_output_path(args.output, "--output") if args.output is not None
               else _default_output(cfg["algo"], cfg["seed"]))
    if run_dir.exists() and not run_dir.is_dir():
        raise UsageError(f"--output: {run_dir} exists and is not a folder")
    created = not run_dir.exists()
    check_output_dir(run_dir, "--output")
    trained = trained_timesteps(cfg)
    whole = "" if trained == cfg["n_timesteps"] else f" (in fact {trained}: whole batches of n_steps × n_envs)"
    print(f"training {cfg['algo']} on {ENV_ID} for {cfg['n_timesteps']} timesteps{whole} → {run_dir}", flush=True)
    try:
        start_run(cfg, run_dir, **common)
    except UsageError:
        if created and not (run_dir / "config.yml").exists():  # refused before it started: leave nothing
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    return 0
