"""``ema-degradation train``: Stable-Baselines3 PPO / SAC / TD3 on ``EMADegradation-v0``, in the
conventions of rl-baselines3-zoo::

    ema-degradation train --algo sac                      # hyperparameters of train/hyperparams/sac.yml
    ema-degradation train --algo sac -n 50000 --seed 3 --env-kwargs preview_steps:20 action_limit:10.0 \\
        --hyperparams gamma:0.995 "policy_kwargs:dict(net_arch=[256, 256])" -o runs/sac_try
    ema-degradation train --resume -o runs/sac_try        # continue a killed run

Hyperparameters: ``train/hyperparams/<algo>.yml``, keyed by env id, zoo format (``n_envs``,
``n_timesteps``, ``policy``, ``normalize``, ``env_kwargs``, ``eval_env_kwargs``, ``policy_kwargs``
as a string such as ``"dict(net_arch=[64, 64])"`` or a mapping, ``lin_<x>`` linear schedules,
``noise_type``/``noise_std`` for TD3/SAC, and any keyword of the algorithm's constructor) plus
two extensions: ``reward_scale`` and ``reward_clip`` (training reward ``clip(scale · r, ±clip)``,
for use with ``normalize: "dict(norm_obs=True, norm_reward=False)"``).
``--hyperparams key:value`` and ``--env-kwargs key:value`` (also ``key=value``; values through
``ast.literal_eval``, a bare word stays a string) override them.

Training env: the batched ``ema_env.sb3.make_sb3_vec_env(n_envs, seed, **env_kwargs)`` in
``VecMonitor`` and ``VecNormalize`` (observations; rewards too, with the algorithm's ``gamma``).
Evaluation: the policy on raw observations through the frozen normalisation
(:class:`train.agents.TrainedAgent`), one episode per seed of ``eval_env_kwargs`` (default: the
training env kwargs), validation seeds ``20000…`` every ``--eval-freq`` steps (the best model is
kept), and at the end the held-out seeds ``10000…`` (``--test-episodes``) for the final and the
best model. ``J = −return`` is the paper's cost ``Σ U_k``.

Run folder (``--output``, default ``runs/<algo>_<seed>_<timestamp>``), every file written atomically:

- ``config.yml``: algo, env id, env kwargs, hyperparameters, seed, command line, versions
- ``model.zip``, ``vecnormalize.pkl``: the final agent (with ``config.yml`` an agent folder for
  :func:`train.agents.load_agent`); ``best/``: the best evaluated agent (same three files)
- ``evaluations.npz``: ``timesteps``, ``results`` (episode returns), ``ep_lengths`` (as SB3's EvalCallback)
- ``checkpoints/``: ``model_<t>_steps.zip``, ``vecnormalize_<t>_steps.pkl``, for SAC/TD3 the latest
  ``replay_buffer_<t>_steps.pkl``, and ``manifest.json`` naming the latest complete checkpoint
  (written last, atomically: a run killed at any moment resumes from a complete checkpoint)
- ``metrics.json``: timesteps, wall time, speed, final and best evaluations (``J``), resumes

Checkpoints and evaluations are taken between rollouts (for SAC/TD3 between environment steps;
for PPO at rollout boundaries), where model, statistics and buffer are consistent. The same seed
on the same machine gives the same run (CPU, ``--threads 1``, deterministic torch algorithms).
"""

from __future__ import annotations

import argparse
import ast
import datetime as _dt
import inspect
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ema_env import ENV_ID

from .agents import ALGOS, TrainedAgent, load_normalizer, run_episodes
from .cli import CLIError
from .io import atomic_save, atomic_write_text

__all__ = [
    "register",
    "run",
    "train",
    "resolve_config",
    "load_hyperparams",
    "parse_key_values",
    "HYPERPARAMS_DIR",
    "EVAL_SEED",
    "TEST_SEED",
]

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: First seed of the validation episodes evaluated during training (model selection).
EVAL_SEED = 20_000
#: First seed of the held-out test episodes evaluated at the end (the project's evaluation seeds).
TEST_SEED = 10_000
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_CHECKPOINT_FREQ = 25_000
DEFAULT_TEST_EPISODES = 10

#: Zoo keys handled here rather than passed to the algorithm's constructor.
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "eval_env_kwargs",
            "noise_type", "noise_std", "reward_scale", "reward_clip")
_NOT_HYPERPARAMS = ("self", "policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model")
_SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")
_NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")
_OFF_POLICY = ("sac", "td3")
#: Flags whose value is part of a run's configuration: not accepted with --resume.
_CONFIG_FLAGS = {
    "seed": "--seed", "env_kwargs": "--env-kwargs", "eval_env_kwargs": "--eval-env-kwargs",
    "hyperparams": "--hyperparams", "n_envs": "--n-envs", "eval_freq": "--eval-freq",
    "eval_episodes": "--eval-episodes", "checkpoint_freq": "--checkpoint-freq",
    "test_episodes": "--test-episodes", "keep_checkpoints": "--keep-checkpoints",
    "hyperparams_file": "--hyperparams-file",
}


def _log(msg: str) -> None:
    print(msg, flush=True)


# ---------------------------------------------------------------------- parsing helpers
def parse_value(text: str) -> Any:
    """``ast.literal_eval(text)``; text that is not a Python literal stays a string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def parse_key_values(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """``["a:1", "b=[2, 3]"]`` → ``{"a": 1, "b": [2, 3]}`` (zoo's ``StoreDict``); CLIError naming ``flag``."""
    out: dict[str, Any] = {}
    for item in items or ():
        cuts = [i for i in (item.find(":"), item.find("=")) if i >= 0]
        if not cuts:
            raise CLIError(f"{flag}: expected key:value (or key=value), got {item!r}")
        cut = min(cuts)
        key, value = item[:cut].strip(), item[cut + 1 :].strip()
        if not key.isidentifier():
            raise CLIError(f"{flag}: {key!r} in {item!r} is not a valid name")
        if value == "":
            raise CLIError(f"{flag}: no value for {key!r} in {item!r}")
        out[key] = parse_value(value)
    return out


def _plain(x: Any) -> Any:
    """YAML/JSON-safe copy (tuples → lists, numpy → Python)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def _positive_int(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if not v.is_integer() or v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(v)


def _non_negative_int(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if not v.is_integer() or v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return int(v)


def _seed_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**31), got {text!r}") from None
    if not 0 <= v < 2**31:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**31), got {text!r}")
    return v


# ---------------------------------------------------------------------- hyperparameters
def _algo_class(algo: str) -> type:
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]


def load_hyperparams(algo: str, path: str | Path | None = None, env_id: str = ENV_ID) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` in the zoo-format YAML file of ``algo``."""
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise CLIError(f"cannot read hyperparameters file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise CLIError(f"{path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or env_id not in data:
        raise CLIError(f"{path} has no entry for {env_id!r} (keys: {sorted(data) if isinstance(data, dict) else []})")
    hp = data[env_id] or {}
    if not isinstance(hp, dict):
        raise CLIError(f"{path}: the entry for {env_id!r} must be a mapping")
    return dict(hp)


def accepted_hyperparams(algo: str) -> list[str]:
    """Keys accepted in the hyperparameters of ``algo``: its constructor's keywords and the zoo keys."""
    params = inspect.signature(_algo_class(algo).__init__).parameters
    keys = [k for k in params if k not in _NOT_HYPERPARAMS]
    zoo = [k for k in ZOO_KEYS if algo in _OFF_POLICY or not k.startswith("noise_")]
    return sorted(set(keys) | set(zoo))


def _algo_default(algo: str, key: str) -> Any:
    return inspect.signature(_algo_class(algo).__init__).parameters[key].default


_EVAL_NAMESPACE: dict[str, Any] | None = None


def _eval_expr(text: str, what: str) -> Any:
    """Evaluate a config expression such as ``dict(net_arch=[64, 64], activation_fn=nn.Tanh)``."""
    global _EVAL_NAMESPACE
    if _EVAL_NAMESPACE is None:
        import torch

        _EVAL_NAMESPACE = {"dict": dict, "list": list, "tuple": tuple, "nn": torch.nn, "th": torch,
                           "torch": torch, "True": True, "False": False, "None": None}
    try:
        return eval(text, {"__builtins__": {}}, dict(_EVAL_NAMESPACE))  # noqa: S307 (user config)
    except Exception as exc:
        raise CLIError(f"{what}: cannot evaluate {text!r}: {exc}") from None


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, str):
        value = _eval_expr(value, "policy_kwargs")
    if not isinstance(value, dict):
        raise CLIError(f"policy_kwargs must be a mapping or a 'dict(...)' string, got {value!r}")
    out = dict(value)
    if isinstance(out.get("activation_fn"), str):
        out["activation_fn"] = _eval_expr(out["activation_fn"], "policy_kwargs activation_fn")
    return out


def _schedule(key: str, value: Any) -> Any:
    from stable_baselines3.common.utils import LinearSchedule

    if isinstance(value, str):
        try:
            if value.startswith("lin_"):
                return LinearSchedule(float(value[4:]), 0.0, 1.0)  # zoo: value · progress_remaining
            return float(value)
        except ValueError:
            raise CLIError(f"{key} must be a number or 'lin_<number>', got {value!r}") from None
    return value


def normalize_kwargs(algo: str, hp: dict[str, Any]) -> dict[str, Any]:
    """VecNormalize keywords from the ``normalize`` entry (bool, ``"dict(...)"`` or a mapping)."""
    value = hp.get("normalize", True)
    if isinstance(value, str):
        value = _eval_expr(value, "normalize")
    if isinstance(value, bool):
        value = {"norm_obs": value, "norm_reward": value}
    if not isinstance(value, dict):
        raise CLIError(f"normalize must be true/false, a mapping or a 'dict(...)' string, got {value!r}")
    bad = sorted(set(value) - set(_NORMALIZE_KEYS))
    if bad:
        raise CLIError(f"normalize: unknown key(s) {bad}; accepted: {list(_NORMALIZE_KEYS)}")
    out = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "clip_reward": 10.0,
           "gamma": float(hp.get("gamma", _algo_default(algo, "gamma"))), "epsilon": 1e-8}
    out.update(value)
    return _plain(out)


def algo_kwargs(algo: str, hp: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(policy, constructor kwargs)`` from resolved hyperparameters (schedules, policy_kwargs,
    action noise built here)."""
    kwargs: dict[str, Any] = {}
    for key, value in hp.items():
        if key in ZOO_KEYS:
            continue
        if key in _SCHEDULE_KEYS:
            kwargs[key] = _schedule(key, value)
        elif key == "policy_kwargs":
            kwargs[key] = _policy_kwargs(value)
        elif key == "train_freq" and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    noise_type = hp.get("noise_type")
    if noise_type is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hp.get("noise_std", 0.1))
        if noise_type == "normal":
            kwargs["action_noise"] = NormalActionNoise(np.zeros(1), std * np.ones(1))
        elif noise_type == "ornstein-uhlenbeck":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(1), std * np.ones(1))
        else:
            raise CLIError(f"noise_type must be 'normal' or 'ornstein-uhlenbeck', got {noise_type!r}")
    return str(hp.get("policy", "MlpPolicy")), kwargs


# ---------------------------------------------------------------------- configuration
def _versions() -> dict[str, Any]:
    import importlib.metadata as md

    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("ema-degradation", "numpy", "scipy", "torch", "stable-baselines3", "gymnasium"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        out["git_commit"] = commit
        out["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = None
    return out


def _check_env_kwargs(kwargs: dict[str, Any], what: str) -> None:
    from ema_env.config import make_config

    try:
        make_config(**kwargs)
    except (TypeError, ValueError) as exc:
        raise CLIError(f"{what}: {exc}") from None


def resolve_config(args: argparse.Namespace) -> dict[str, Any]:
    """The run configuration from the YAML file and the CLI flags (CLIError on any bad value)."""
    algo = args.algo
    if algo is None:
        raise CLIError(f"--algo is required (one of {', '.join(ALGOS)})")
    yml = Path(args.hyperparams_file) if args.hyperparams_file else HYPERPARAMS_DIR / f"{algo}.yml"
    hp = load_hyperparams(algo, yml)
    cli_hp = parse_key_values(args.hyperparams, "--hyperparams")
    accepted = accepted_hyperparams(algo)
    for source, d in ((str(yml), hp), ("--hyperparams", cli_hp)):
        bad = sorted(set(d) - set(accepted))
        if bad:
            raise CLIError(f"{source}: unknown hyperparameter(s) {bad} for {algo}; accepted: {accepted}")
    env_kwargs = dict(hp.pop("env_kwargs", None) or {})
    env_kwargs.update(cli_hp.pop("env_kwargs", None) or {})
    cli_env = parse_key_values(args.env_kwargs, "--env-kwargs")
    env_kwargs.update(cli_env)
    eval_over = dict(hp.pop("eval_env_kwargs", None) or {})
    eval_over.update(cli_hp.pop("eval_env_kwargs", None) or {})
    eval_over.update(parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs"))
    hp.update(cli_hp)
    env_kwargs, eval_over = _plain(env_kwargs), _plain(eval_over)
    _check_env_kwargs(env_kwargs, "--env-kwargs" if cli_env else f"env_kwargs ({yml})")
    eval_env_kwargs = {**env_kwargs, **eval_over}
    _check_env_kwargs(eval_env_kwargs, "--eval-env-kwargs")

    n_timesteps = args.timesteps if args.timesteps is not None else hp.pop("n_timesteps", None)
    hp.pop("n_timesteps", None)
    n_envs = args.n_envs if args.n_envs is not None else hp.pop("n_envs", 1)
    hp.pop("n_envs", None)
    for name, value, flag in (("n_timesteps", n_timesteps, "--timesteps"), ("n_envs", n_envs, "--n-envs")):
        try:
            ok = value is not None and float(value).is_integer() and float(value) >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CLIError(f"{name} ({flag} or {yml}) must be a positive integer, got {value!r}")
    n_timesteps, n_envs = int(float(n_timesteps)), int(float(n_envs))
    hp.setdefault("policy", "MlpPolicy")
    hp = _plain(hp)
    norm = normalize_kwargs(algo, hp)
    algo_kwargs(algo, hp)  # validates schedules, policy_kwargs, noise
    _reward_scaling(hp.get("reward_scale"), hp.get("reward_clip"))
    if args.tensorboard and not _tensorboard_available():
        raise CLIError("--tensorboard needs the 'tensorboard' package, which is not installed "
                       "(pip install tensorboard)")

    seed = 0 if args.seed is None else args.seed
    eval_freq = DEFAULT_EVAL_FREQ if args.eval_freq is None else args.eval_freq
    eval_episodes = DEFAULT_EVAL_EPISODES if args.eval_episodes is None else args.eval_episodes
    ckpt_freq = DEFAULT_CHECKPOINT_FREQ if args.checkpoint_freq is None else args.checkpoint_freq
    test_episodes = DEFAULT_TEST_EPISODES if args.test_episodes is None else args.test_episodes
    return {
        "algo": algo,
        "env_id": ENV_ID,
        "seed": int(seed),
        "n_timesteps": n_timesteps,
        "n_envs": n_envs,
        "env_kwargs": env_kwargs,
        "eval_env_kwargs": eval_env_kwargs,
        "hyperparams": hp,
        "normalize": norm,
        "eval": {"freq": int(eval_freq), "episodes": int(eval_episodes), "seed": EVAL_SEED},
        "test": {"seeds": list(range(TEST_SEED, TEST_SEED + int(test_episodes)))},
        "checkpoint_freq": int(ckpt_freq),
        "keep_checkpoints": int(args.keep_checkpoints or 0),
        "hyperparams_file": str(yml),
    }


def _tensorboard_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("tensorboard") is not None


# ---------------------------------------------------------------------- training
def _ckpt_name(kind: str, t: int) -> str:
    ext = "zip" if kind in ("model", "best_model") else "pkl"
    return f"{kind}_{t}_steps.{ext}"


def _ckpt_step(name: str) -> int | None:
    """The timestep in a checkpoint file name, None for other files."""
    stem = name.rsplit(".", 1)[0]
    if not stem.endswith("_steps"):
        return None
    try:
        return int(stem[: -len("_steps")].rsplit("_", 1)[1])
    except (IndexError, ValueError):
        return None


def _derived_seed(seed: int, t: int) -> int:
    """Seed for a run resumed at timestep ``t`` (fresh episodes, yet reproducible)."""
    return int(np.random.SeedSequence([seed, t]).generate_state(1)[0] % (2**31))


def _copy_file(src: Path, dst: Path) -> None:
    atomic_save(dst, lambda tmp: shutil.copyfile(src, tmp))


def _reward_scaling(scale: Any, clip: Any) -> tuple[float, float | None]:
    def ok(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0

    if (scale is not None and not ok(scale)) or (clip is not None and not ok(clip)):
        raise CLIError(f"reward_scale and reward_clip must be positive numbers, got {scale!r} and {clip!r}")
    return (1.0 if scale is None else float(scale)), (None if clip is None else float(clip))


def _scaled_reward_env(venv: Any, scale: float | None, clip: float | None) -> Any:
    """``venv`` whose rewards are ``clip(scale · r, −clip, clip)`` (training only; VecMonitor below
    it still records the raw returns)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    scale, bound = _reward_scaling(scale, clip)

    class ScaledReward(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rew, dones, infos = self.venv.step_wait()
            rew = rew * scale
            if bound is not None:
                rew = np.clip(rew, -bound, bound)
            return obs, rew, dones, infos

    return ScaledReward(venv)


def _run_callback(trainer: Trainer) -> Any:
    """SB3 callback: evaluations and checkpoints at rollout starts (see the module docstring)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RunCallback(BaseCallback):
        def _on_rollout_start(self) -> None:
            trainer.on_boundary()

        def _on_step(self) -> bool:
            return True

    return RunCallback(verbose=0)


class Trainer:
    """One training run in ``run_dir`` (fresh or resumed from its latest checkpoint)."""

    def __init__(self, cfg: dict[str, Any], run_dir: Path, device: str = "cpu",
                 tensorboard: str | None = None, progress: bool = False, verbose: int = 1) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.device = device
        self.tensorboard = tensorboard
        self.progress = progress
        self.verbose = verbose
        self.algo = cfg["algo"]
        self.off_policy = self.algo in _OFF_POLICY
        self.model: Any = None
        self.train_env: Any = None
        self.evaluations: dict[str, list] = {"timesteps": [], "results": [], "ep_lengths": []}
        self.best: dict[str, Any] | None = None
        self.last_eval_t = 0
        self.last_ckpt_t = 0
        self.ckpts: list[int] = []
        self.wall_before = 0.0
        self.overhead_before = 0.0
        self.segments: list[dict[str, Any]] = []
        self.t_start = time.perf_counter()
        self.overhead = 0.0

    # ------------------------------------------------------------------ build
    def _make_train_env(self, seed: int | None, normalize: bool = True):
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from ema_env.sb3 import make_sb3_vec_env

        venv = VecMonitor(make_sb3_vec_env(n_envs=self.cfg["n_envs"], seed=seed, **self.cfg["env_kwargs"]))
        hp = self.cfg["hyperparams"]
        if hp.get("reward_scale") is not None or hp.get("reward_clip") is not None:
            venv = _scaled_reward_env(venv, hp.get("reward_scale"), hp.get("reward_clip"))
        return VecNormalize(venv, training=True, **self.cfg["normalize"]) if normalize else venv

    def build_fresh(self) -> None:
        """A new model (raises CLIError if the hyperparameters are rejected)."""
        cls = _algo_class(self.algo)
        seed = self.cfg["seed"]
        self.train_env = self._make_train_env(seed)
        policy, kwargs = algo_kwargs(self.algo, self.cfg["hyperparams"])
        try:
            self.model = cls(policy, self.train_env, seed=seed, device=self.device, verbose=self.verbose,
                             tensorboard_log=self.tensorboard, **kwargs)
        except (TypeError, ValueError, AssertionError, KeyError) as exc:
            raise CLIError(f"invalid hyperparameters for {self.algo} ({self.cfg['hyperparams_file']} / "
                           f"--hyperparams): {exc}") from None
        self.segments = [{"start": 0, "resumed_from": None}]

    def build_resumed(self, manifest: dict[str, Any]) -> None:
        """Model, statistics and (SAC/TD3) replay buffer of the checkpoint ``manifest`` names."""
        from stable_baselines3.common.vec_env import VecNormalize

        t = int(manifest["timesteps"])
        ck = self.ckpt_dir
        env = VecNormalize.load(str(ck / manifest["vecnormalize"]), self._make_train_env(None, normalize=False))
        env.training = True
        env.norm_reward = bool(self.cfg["normalize"]["norm_reward"])
        self.train_env = env
        cls = _algo_class(self.algo)
        self.model = cls.load(ck / manifest["model"], env=env, device=self.device)
        self.model.verbose = self.verbose
        self.model.tensorboard_log = self.tensorboard
        if self.model.num_timesteps != t:
            raise RuntimeError(f"checkpoint {manifest['model']} holds {self.model.num_timesteps} timesteps, "
                               f"the manifest says {t}")
        self.model.set_random_seed(_derived_seed(self.cfg["seed"], t))
        segment: dict[str, Any] = {"start": t, "resumed_from": t}
        if self.off_policy:
            self.model.load_replay_buffer(ck / manifest["replay_buffer"])
            rb = self.model.replay_buffer
            segment["replay_buffer_loaded"] = manifest["replay_buffer"]
            segment["replay_buffer_transitions"] = int((rb.buffer_size if rb.full else rb.pos) * rb.n_envs)
        ev = manifest["evaluations"]
        self.evaluations = {k: [list(x) if isinstance(x, list) else x for x in ev[k]] for k in self.evaluations}
        self.best = manifest.get("best")
        self.last_eval_t = int(manifest.get("last_eval", 0))
        self.last_ckpt_t = t
        self.ckpts = list(manifest.get("checkpoints", [t]))
        self.wall_before = float(manifest.get("wall_time_s", 0.0))
        self.overhead_before = float(manifest.get("overhead_s", 0.0))
        self.segments = list(manifest.get("segments", [])) + [segment]
        self._restore_best_folder()
        self._write_evaluations()
        _log(f"resumed {self.run_dir} from checkpoint at {t} timesteps"
             + (f" (replay buffer: {segment['replay_buffer_transitions']} transitions)" if self.off_policy else ""))

    # ------------------------------------------------------------------ files
    def _remove_stale(self, manifest: dict[str, Any] | None) -> None:
        """Delete temporary files of a killed write and checkpoint files newer than ``manifest``."""
        t = int(manifest["timesteps"]) if manifest else -1
        best_t = int(manifest["best"]["timesteps"]) if manifest and manifest.get("best") else -1
        for folder in (self.run_dir, self.ckpt_dir, self.run_dir / "best"):
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                if p.name.startswith(".") and ".tmp" in p.name:
                    p.unlink(missing_ok=True)
                elif folder == self.ckpt_dir and p.name != "manifest.json":
                    step = _ckpt_step(p.name)
                    if step is None:
                        continue
                    if p.name.startswith("best_"):
                        if step != best_t:
                            p.unlink(missing_ok=True)
                    elif step > t:
                        p.unlink(missing_ok=True)

    def _restore_best_folder(self) -> None:
        best_dir = self.run_dir / "best"
        if self.best is None:
            shutil.rmtree(best_dir, ignore_errors=True)
            return
        _copy_file(self.ckpt_dir / self.best["model"], best_dir / "model.zip")
        _copy_file(self.ckpt_dir / self.best["vecnormalize"], best_dir / "vecnormalize.pkl")
        _copy_file(self.run_dir / "config.yml", best_dir / "config.yml")
        atomic_write_text(best_dir / "best.json", json.dumps(self.best, indent=2) + "\n")

    def _write_evaluations(self) -> None:
        ev = self.evaluations
        shape = (len(ev["timesteps"]), self.cfg["eval"]["episodes"])

        def save(tmp: str) -> None:
            np.savez(tmp, timesteps=np.asarray(ev["timesteps"], dtype=np.int64),
                     results=np.asarray(ev["results"], dtype=np.float64).reshape(shape),
                     ep_lengths=np.asarray(ev["ep_lengths"], dtype=np.int64).reshape(shape))

        atomic_save(self.run_dir / "evaluations.npz", save)

    def _wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    # ------------------------------------------------------------------ evaluation / checkpoints
    def agent(self) -> TrainedAgent:
        """The current policy with the current (frozen for evaluation) normalisation."""
        return TrainedAgent(self.model, self.train_env, self.cfg, name=self.run_dir.name, path=self.run_dir)

    def evaluate(self, seeds: Sequence[int], agent: TrainedAgent | None = None) -> tuple[np.ndarray, np.ndarray]:
        return run_episodes(agent or self.agent(), self.cfg["eval_env_kwargs"], seeds)

    def on_boundary(self) -> None:
        t0 = time.perf_counter()
        t = int(self.model.num_timesteps)
        freq, ck = self.cfg["eval"]["freq"], self.cfg["checkpoint_freq"]
        if freq > 0 and t // freq > self.last_eval_t // freq:
            self.do_eval(t)
        if ck > 0 and t // ck > self.last_ckpt_t // ck:
            self.save_checkpoint(t)
        self.overhead += time.perf_counter() - t0

    def do_eval(self, t: int) -> None:
        e = self.cfg["eval"]
        returns, lengths = self.evaluate(range(e["seed"], e["seed"] + e["episodes"]))
        self.evaluations["timesteps"].append(t)
        self.evaluations["results"].append(returns.tolist())
        self.evaluations["ep_lengths"].append(lengths.tolist())
        self.last_eval_t = t
        self._write_evaluations()
        mean = float(returns.mean())
        new_best = self.best is None or mean > self.best["mean_reward"]
        if new_best:
            best = {"timesteps": t, "mean_reward": mean, "J_mean": -mean,
                    "model": _ckpt_name("best_model", t), "vecnormalize": _ckpt_name("best_vecnormalize", t)}
            atomic_save(self.ckpt_dir / best["model"], self.model.save)
            atomic_save(self.ckpt_dir / best["vecnormalize"], self.train_env.save)
            self.best = best
            self._restore_best_folder()
        note = "new best" if new_best else f"best J={self.best['J_mean']:.6g} at {self.best['timesteps']}"
        _log(f"[eval] timesteps={t} J={-mean:.6g} ± {returns.std():.3g} ({len(returns)} episodes)  {note}"
             f"  wall={self._wall():.0f}s")

    def save_checkpoint(self, t: int) -> None:
        ck = self.ckpt_dir
        manifest: dict[str, Any] = {
            "format": 1,
            "algo": self.algo,
            "timesteps": t,
            "model": _ckpt_name("model", t),
            "vecnormalize": _ckpt_name("vecnormalize", t),
            "replay_buffer": _ckpt_name("replay_buffer", t) if self.off_policy else None,
        }
        atomic_save(ck / manifest["model"], self.model.save)
        atomic_save(ck / manifest["vecnormalize"], self.train_env.save)
        if self.off_policy:
            atomic_save(ck / manifest["replay_buffer"], self.model.save_replay_buffer)
        if t not in self.ckpts:
            self.ckpts.append(t)
        keep = self.cfg.get("keep_checkpoints", 0)
        drop = self.ckpts[:-keep] if keep and len(self.ckpts) > keep else []
        self.ckpts = [c for c in self.ckpts if c not in drop]
        segments = [dict(s) for s in self.segments]
        segments[-1]["end"] = t
        manifest.update(
            evaluations=self.evaluations,
            last_eval=self.last_eval_t,
            best=self.best,
            checkpoints=self.ckpts,
            wall_time_s=self._wall(),
            overhead_s=self.overhead_before + self.overhead,
            segments=segments,
            written=_dt.datetime.now().isoformat(timespec="seconds"),
        )
        atomic_write_text(ck / "manifest.json", json.dumps(_plain(manifest), indent=1) + "\n")
        self.last_ckpt_t = t
        # Only now that the manifest names the new checkpoint, drop what it supersedes.
        for p in ck.iterdir():
            step = _ckpt_step(p.name)
            if step is None:
                continue
            if p.name.startswith("replay_buffer_") and step < t:
                p.unlink(missing_ok=True)
            elif p.name.startswith("best_") and self.best is not None and step < self.best["timesteps"]:
                p.unlink(missing_ok=True)
            elif p.name.startswith(("model_", "vecnormalize_")) and step in drop:
                p.unlink(missing_ok=True)

    # ------------------------------------------------------------------ run
    def learn(self) -> None:
        remaining = self.cfg["n_timesteps"] - int(self.model.num_timesteps)
        if remaining <= 0:
            return
        log_interval = 1 if self.algo == "ppo" else 4
        self.model.learn(
            total_timesteps=remaining,
            callback=_run_callback(self),
            log_interval=log_interval,
            tb_log_name=self.run_dir.name,
            reset_num_timesteps=self.model.num_timesteps == 0,
            progress_bar=self.progress,
        )

    def finalize(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        t = int(self.model.num_timesteps)
        if not self.evaluations["timesteps"] or self.evaluations["timesteps"][-1] != t:
            self.do_eval(t)
        self.overhead += time.perf_counter() - t0
        if self.last_ckpt_t != t or not (self.ckpt_dir / "manifest.json").exists():
            self.save_checkpoint(t)
        atomic_save(self.run_dir / "model.zip", self.model.save)
        atomic_save(self.run_dir / "vecnormalize.pkl", self.train_env.save)
        wall = self._wall()
        overhead = self.overhead_before + self.overhead
        steps_this = t - int(self.segments[-1]["start"])

        def stats(returns: np.ndarray) -> dict[str, Any]:
            return {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
                    "J_mean": float(-returns.mean()), "J_std": float(returns.std()),
                    "J": [float(-r) for r in returns]}

        final_eval = np.asarray(self.evaluations["results"][-1], dtype=np.float64)
        e = self.cfg["eval"]
        metrics: dict[str, Any] = {
            "algo": self.algo,
            "env_id": ENV_ID,
            "run": self.run_dir.name,
            "timesteps": t,
            "n_timesteps": self.cfg["n_timesteps"],
            "wall_time_s": wall,
            "train_time_s": wall - overhead,
            "steps_per_s": t / max(wall - overhead, 1e-9),
            "steps_per_s_last_segment": steps_this / max(time.perf_counter() - self.t_start - self.overhead, 1e-9),
            "eval_env_kwargs": self.cfg["eval_env_kwargs"],
            "final_eval": {"timesteps": t, "seeds": list(range(e["seed"], e["seed"] + e["episodes"])),
                           **stats(final_eval)},
            "best_eval": self.best,
            "segments": [dict(s, end=s.get("end", t)) for s in self.segments],
        }
        seeds = self.cfg["test"]["seeds"]
        if seeds:
            test = {"seeds": seeds, "final": stats(self.evaluate(seeds)[0])}
            if self.best is not None:
                best_agent = TrainedAgent(
                    _algo_class(self.algo).load(self.ckpt_dir / self.best["model"], device=self.device),
                    load_normalizer(self.ckpt_dir / self.best["vecnormalize"]), self.cfg,
                    name=f"{self.run_dir.name}-best")
                test["best"] = {"timesteps": self.best["timesteps"], **stats(self.evaluate(seeds, best_agent)[0])}
            metrics["test"] = test
        atomic_write_text(self.run_dir / "metrics.json", json.dumps(_plain(metrics), indent=2) + "\n")
        msg = f"done: {t} timesteps in {wall:.0f} s ({metrics['steps_per_s']:.0f} steps/s training)"
        msg += f"; final J={metrics['final_eval']['J_mean']:.6g} (validation)"
        if seeds:
            msg += f", test J={metrics['test']['final']['J_mean']:.6g}"
            if "best" in metrics["test"]:
                msg += f", best model test J={metrics['test']['best']['J_mean']:.6g}"
        _log(msg)
        return metrics


def _configure_torch(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(threads)
    except RuntimeError:  # already set (or parallel work started) in this process
        pass
    torch.use_deterministic_algorithms(True, warn_only=True)


def train(cfg: dict[str, Any], run_dir: str | Path, *, resume: bool = False, device: str = "cpu",
          threads: int = 1, tensorboard: str | None = None, progress: bool = False, verbose: int = 1,
          command: Sequence[str] | None = None) -> dict[str, Any]:
    """Run (or, with ``resume``, continue) the training configured by ``cfg`` in ``run_dir``;
    returns the metrics. ``cfg`` as :func:`resolve_config` gives it (with ``resume``, the
    ``config.yml`` of the run)."""
    _configure_torch(threads)
    run_dir = Path(run_dir)
    trainer = Trainer(cfg, run_dir, device=device, tensorboard=tensorboard, progress=progress, verbose=verbose)
    manifest_path = trainer.ckpt_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if resume and manifest_path.exists() else None
    if resume:
        trainer._remove_stale(manifest)
    if manifest is not None:
        trainer.build_resumed(manifest)
    else:
        trainer.build_fresh()
        if resume:
            _log(f"{run_dir}: no checkpoint yet, starting from 0 timesteps")
            shutil.rmtree(run_dir / "best", ignore_errors=True)
        else:
            run_dir.mkdir(parents=True, exist_ok=True)
            cfg = dict(cfg)
            cfg["name"] = run_dir.name
            cfg["command"] = shlex.join(command if command is not None else sys.argv)
            cfg["cwd"] = os.getcwd()
            cfg["created"] = _dt.datetime.now().isoformat(timespec="seconds")
            cfg["versions"] = _versions()
            atomic_write_text(run_dir / "config.yml", yaml.safe_dump(_plain(cfg), sort_keys=False))
            trainer.cfg = cfg
    trainer.learn()
    return trainer.finalize()


# ---------------------------------------------------------------------- CLI
def register(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help="train a Stable-Baselines3 agent (PPO, SAC, TD3) on EMADegradation-v0",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "Hyperparameters come from train/hyperparams/<algo>.yml (zoo format); flags override them. "
            "Values of key:value flags are Python literals (ast.literal_eval); a bare word is a string. "
            "Resume a killed run with: ema-degradation train --resume -o RUN_DIR"
        ),
    )
    p.add_argument("--algo", choices=ALGOS, help="algorithm (required unless --resume)")
    p.add_argument("-n", "--timesteps", type=_positive_int, metavar="N",
                   help="total training timesteps (default: n_timesteps of the YAML file)")
    p.add_argument("--seed", type=_seed_int, help="random seed (default 0)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="env kwargs, e.g. preview_steps:20")
    p.add_argument("--eval-env-kwargs", nargs="+", metavar="KEY:VALUE",
                   help="env kwargs of the evaluation env, over the training ones (e.g. episode_steps:3000)")
    p.add_argument("--hyperparams", nargs="+", metavar="KEY:VALUE",
                   help="hyperparameter overrides, e.g. gamma:0.995 learning_rate:lin_3e-4")
    p.add_argument("--hyperparams-file", metavar="YML", help="zoo-format YAML file (default train/hyperparams/<algo>.yml)")
    p.add_argument("--n-envs", type=_positive_int, metavar="N", help="number of training environments")
    p.add_argument("-o", "--output", metavar="DIR", help="run folder (default runs/<algo>_<seed>_<timestamp>)")
    p.add_argument("--eval-freq", type=_non_negative_int, metavar="STEPS",
                   help=f"evaluate every STEPS timesteps, 0: only at the end (default {DEFAULT_EVAL_FREQ})")
    p.add_argument("--eval-episodes", type=_positive_int, metavar="N",
                   help=f"validation episodes per evaluation (default {DEFAULT_EVAL_EPISODES})")
    p.add_argument("--test-episodes", type=_non_negative_int, metavar="N",
                   help=f"held-out test episodes (seeds {TEST_SEED}…) at the end, 0: none "
                        f"(default {DEFAULT_TEST_EPISODES})")
    p.add_argument("--checkpoint-freq", type=_non_negative_int, metavar="STEPS",
                   help=f"checkpoint every STEPS timesteps, 0: only at the end (default {DEFAULT_CHECKPOINT_FREQ})")
    p.add_argument("--keep-checkpoints", type=_non_negative_int, metavar="K",
                   help="keep only the K latest model checkpoints (default 0: all)")
    p.add_argument("--tensorboard", metavar="DIR", help="TensorBoard log folder (needs tensorboard)")
    p.add_argument("--resume", action="store_true", help="continue the run in --output from its latest checkpoint")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=False,
                   help="show SB3's progress bar")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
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


def _resume_config(args: argparse.Namespace) -> dict[str, Any]:
    if not args.output:
        raise CLIError("--resume needs -o/--output RUN_DIR")
    run_dir = Path(args.output)
    cfg_path = run_dir / "config.yml"
    if not cfg_path.is_file():
        raise CLIError(f"--resume: {cfg_path} does not exist (not a run folder, or the run was killed "
                       "before it started: start it again without --resume)")
    given = [flag for name, flag in _CONFIG_FLAGS.items() if getattr(args, name) is not None]
    if given:
        raise CLIError(f"--resume continues the run as configured in {cfg_path}; {', '.join(given)} "
                       "cannot be changed (only -n/--timesteps, --progress, --device, --threads, --tensorboard)")
    with open(cfg_path, encoding="utf-8") as fh:
        cfg = yaml.safe_load(fh)
    if args.algo is not None and args.algo != cfg.get("algo"):
        raise CLIError(f"--algo {args.algo}: the run in {run_dir} is {cfg.get('algo')}")
    if args.tensorboard and not _tensorboard_available():
        raise CLIError("--tensorboard needs the 'tensorboard' package, which is not installed "
                       "(pip install tensorboard)")
    if args.timesteps is not None and args.timesteps != cfg["n_timesteps"]:
        cfg["n_timesteps"] = int(args.timesteps)
    cfg.setdefault("resumes", []).append(
        {"command": shlex.join(sys.argv), "at": _dt.datetime.now().isoformat(timespec="seconds"),
         "n_timesteps": cfg["n_timesteps"]})
    atomic_write_text(cfg_path, yaml.safe_dump(_plain(cfg), sort_keys=False))
    return cfg


def run(args: argparse.Namespace) -> int:
    if args.resume:
        cfg = _resume_config(args)
        run_dir = Path(args.output)
        metrics_path = run_dir / "metrics.json"
        if metrics_path.exists():
            done = json.loads(metrics_path.read_text())
            if done.get("timesteps", 0) >= cfg["n_timesteps"]:
                _log(f"{run_dir}: already complete ({done['timesteps']} timesteps)")
                return 0
    else:
        cfg = resolve_config(args)
        run_dir = Path(args.output) if args.output else _default_output(cfg["algo"], cfg["seed"])
        if run_dir.exists() and (run_dir / "config.yml").exists():
            raise CLIError(f"--output: {run_dir} already holds a run; continue it with --resume or choose "
                           "another folder")
        if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
            raise CLIError(f"--output: {run_dir} exists and is not an empty folder")
    _log(f"training {cfg['algo']} on {ENV_ID} for {cfg['n_timesteps']} timesteps → {run_dir}")
    train(cfg, run_dir, resume=args.resume, device=args.device, threads=args.threads,
          tensorboard=args.tensorboard, progress=args.progress, verbose=args.verbose)
    return 0
