"""The configuration of a training run: resolved once from the hyperparameters file and the
overrides, validated, and recorded in the run folder's ``config.yml``.

A run configuration is a plain mapping (YAML-safe): ``algo``, ``env_id``, ``seed``,
``n_timesteps``, ``n_envs``, ``env_kwargs``, ``eval_env_kwargs`` (the training kwargs with the
evaluation overrides), ``hyperparams`` (the rest of the zoo entry, overrides applied),
``normalize`` (VecNormalize keywords), ``eval`` (``freq``, ``episodes``, first ``seed``),
``test`` (``seeds``), ``checkpoint_freq``, ``keep_checkpoints`` and ``hyperparams_file`` (relative
to the repository, :func:`train.provenance.portable_path`); when the run starts, ``name``,
``command`` (as typed), ``created`` and ``versions`` are added.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ema_env import ENV_ID
from ema_env.batched import check_num_envs
from ema_env.config import make_config

from ..errors import UsageError, user_input
from ..io import read_yaml, to_jsonable
from ..provenance import portable_path
from .algorithms import ALGOS, OFF_POLICY, RESIDUAL
from .hyperparams import (
    HYPERPARAMS_DIR,
    algo_kwargs,
    check_candidate_rows,
    check_hyperparams,
    load_hyperparams,
    normalize_kwargs,
    reward_scaling,
)

__all__ = [
    "EVAL_SEED",
    "TEST_SEED",
    "DEFAULT_EVAL_FREQ",
    "DEFAULT_EVAL_EPISODES",
    "DEFAULT_CHECKPOINT_FREQ",
    "DEFAULT_TEST_EPISODES",
    "resolve_config",
    "trained_timesteps",
    "replay_buffer_bytes",
    "read_run_config",
    "dump_config",
    "now",
]

#: First seed of the validation episodes evaluated during training (model selection).
EVAL_SEED = 20_000
#: First seed of the held-out test episodes evaluated at the end.
TEST_SEED = 10_000
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_CHECKPOINT_FREQ = 25_000
DEFAULT_TEST_EPISODES = 10


def now() -> str:
    return _dt.datetime.now().isoformat(timespec="seconds")


def _positive_integer(name: str, value: Any, source: str) -> int:
    try:
        ok = value is not None and not isinstance(value, bool) and float(value).is_integer() and float(value) >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise UsageError(f"{name} ({source}) must be a positive integer, got {value!r}")
    return int(float(value))


def _check_q1_choice(env_kw: dict[str, Any], source: str) -> None:
    """``Q1`` and ``q1_range`` are not both given (with ``q1_range`` each episode draws its own
    ``Q1``, so a fixed ``Q1`` would be ignored).

    Raises:
        UsageError: naming ``source``, ``Q1`` and ``q1_range``.
    """
    if env_kw.get("Q1") is not None and env_kw.get("q1_range") is not None:
        raise UsageError(f"{source}: Q1 ({env_kw['Q1']!r}) and q1_range ({env_kw['q1_range']!r}) are both given; "
                         "with q1_range every episode draws its own Q1 and Q1 would be ignored: give Q1 with "
                         "q1_range:None, or q1_range alone (q1_range:(x,x) for one value)")


def _check_lspi_batch(algo: str, hp: dict[str, Any], steps: int, envs: int, source: str) -> None:
    """LSPI (``lspi``, ``lspi_q1``, ``residual_lspi``) collects ``n_steps × n_envs`` transitions
    before each policy improvement, so it cannot train fewer timesteps than that.

    Raises:
        UsageError: naming ``n_timesteps`` (``-n``), ``n_steps`` and ``n_envs``.
    """
    batch = lspi_batch(algo, hp, envs)  # 0 for another algorithm
    if steps < batch:
        raise UsageError(f"n_timesteps (-n/--timesteps or {source}) is {steps}, less than one {algo} batch: it "
                         f"collects n_steps × n_envs = {batch // envs} × {envs} = {batch} steps before each policy "
                         f"improvement; give -n >= {batch}, or lower n_steps/n_envs")


def lspi_batch(algo: str, hp: dict[str, Any], envs: int) -> int:
    """Timesteps of one LSPI batch (``n_steps × n_envs``; 0 for another algorithm)."""
    if algo not in ("lspi", "lspi_q1", "residual_lspi"):
        return 0
    from .hyperparams import algo_default

    return int(hp.get("n_steps", algo_default(algo, "n_steps", 1000))) * envs


def trained_timesteps(cfg: dict[str, Any]) -> int:
    """The timesteps a run of ``cfg`` trains: ``n_timesteps``, completed to a whole batch for LSPI
    (which improves its policy after every ``n_steps × n_envs`` transitions)."""
    batch = lspi_batch(cfg["algo"], cfg["hyperparams"], cfg["n_envs"])
    steps = int(cfg["n_timesteps"])
    return -(-steps // batch) * batch if batch else steps


def _physical_memory() -> int | None:
    """Bytes of this machine's physical memory (None if unknown)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def _buffer_size(algo: str, hp: dict[str, Any]) -> int:
    """``buffer_size`` of ``hp``, else the algorithm's default."""
    from .hyperparams import algo_default

    return int(float(hp.get("buffer_size", algo_default(algo, "buffer_size", 1_000_000))))


def replay_buffer_bytes(algo: str, hp: dict[str, Any], train_config: Any, envs: int) -> int:
    """Bytes of Stable-Baselines3's ``ReplayBuffer`` of an off-policy run (0 otherwise): per
    transition the observation and the next one (the env's observation dtype, times
    ``frame_stack``), the action (float32) and reward, done and timeout (float32 each)."""
    if algo not in OFF_POLICY:
        return 0
    rows = max(_buffer_size(algo, hp) // envs, 1) * envs
    obs_dim = train_config.obs_dim * int(hp.get("frame_stack", 1))
    obs_item = np.dtype(train_config.observation_dtype).itemsize
    return rows * (2 * obs_dim * obs_item + 4 + 3 * 4)


def _check_replay_buffer(algo: str, hp: dict[str, Any], train_config: Any, envs: int, source: str) -> None:
    """The replay buffer fits in this machine's memory (it is allocated whole at the start).

    Raises:
        UsageError: naming ``buffer_size``, the estimate and the memory.
    """
    need, have = replay_buffer_bytes(algo, hp, train_config, envs), _physical_memory()
    if have is not None and need > have:
        size = _buffer_size(algo, hp)
        per = need // max(size, 1)
        raise UsageError(f"{source} / --hyperparams: buffer_size {hp.get('buffer_size', size)!r} needs a replay buffer of "
                         f"about {_size(need)} ({per} bytes per transition), more than this machine's memory "
                         f"({_size(have)}); give buffer_size <= {have // max(per, 1)}")


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def resolve_config(
    algo: str | None,
    *,
    hyperparams_file: str | Path | None = None,
    hyperparams: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    eval_env_kwargs: dict[str, Any] | None = None,
    timesteps: int | None = None,
    seed: int | None = None,
    n_envs: int | None = None,
    eval_freq: int | None = None,
    eval_episodes: int | None = None,
    test_episodes: int | None = None,
    checkpoint_freq: int | None = None,
    keep_checkpoints: int | None = None,
) -> dict[str, Any]:
    """The run configuration (module docstring) from the YAML file of ``algo`` (or
    ``hyperparams_file``) and the overrides; every value is checked here, before training.

    Raises:
        UsageError: any bad value, naming the flag or file it came from.
    """
    if algo is None:
        raise UsageError(f"--algo is required (one of {', '.join(ALGOS)})")
    if algo not in ALGOS:
        raise UsageError(f"--algo must be one of {ALGOS}, got {algo!r}")
    yml = Path(hyperparams_file) if hyperparams_file else HYPERPARAMS_DIR / f"{algo}.yml"
    hp = load_hyperparams(algo, yml)
    yml_name = portable_path(yml)  # in messages and the record
    cli_hp = dict(hyperparams or {})
    check_hyperparams(algo, hp, yml_name)
    check_hyperparams(algo, cli_hp, "--hyperparams")
    env_kw = dict(hp.pop("env_kwargs", None) or {})
    env_kw.update(cli_hp.pop("env_kwargs", None) or {})
    env_kw.update(env_kwargs or {})
    eval_over = dict(hp.pop("eval_env_kwargs", None) or {})
    eval_over.update(cli_hp.pop("eval_env_kwargs", None) or {})
    eval_over.update(eval_env_kwargs or {})
    hp.update(cli_hp)
    env_kw, eval_over = to_jsonable(env_kw), to_jsonable(eval_over)
    eval_kw = {**env_kw, **eval_over}
    _check_q1_choice(env_kw, "--env-kwargs" if env_kwargs else f"env_kwargs ({yml_name})")
    _check_q1_choice(eval_kw, "--eval-env-kwargs or eval_env_kwargs")
    with user_input("--env-kwargs" if env_kwargs else f"env_kwargs ({yml_name})"):
        train_config = make_config(**env_kw)
    with user_input("--eval-env-kwargs"):
        make_config(**eval_kw)

    steps = timesteps if timesteps is not None else hp.get("n_timesteps")
    hp.pop("n_timesteps", None)
    envs = n_envs if n_envs is not None else hp.get("n_envs", 1)
    hp.pop("n_envs", None)
    steps = _positive_integer("n_timesteps", steps, f"--timesteps or {yml_name}")
    envs = _positive_integer("n_envs", envs, f"--n-envs or {yml_name}")
    with user_input(f"--n-envs or {yml_name}"):
        check_num_envs(train_config, envs, "n_envs")
    check_hyperparams(algo, {**hp, "n_envs": envs}, f"{yml_name} / --hyperparams")
    check_candidate_rows(algo, envs, hp, f"--n-envs or {yml_name} / --hyperparams")
    if algo in RESIDUAL:  # the settings together, and the base's window within the agent's
        from .residual import ResidualSettings

        try:
            ResidualSettings.from_hyperparams(hp, train_config.preview_steps)
        except ValueError as exc:
            raise UsageError(f"{yml_name} / --hyperparams: {exc}") from None
    hp.setdefault("policy", "MlpPolicy")
    hp = to_jsonable(hp)
    norm = normalize_kwargs(algo, hp)
    algo_kwargs(algo, hp)  # validates schedules, policy_kwargs, noise
    reward_scaling(hp.get("reward_scale"), hp.get("reward_clip"))
    if algo == "lspi_q1" and (train_config.q1_range is None or train_config.terminal_cost):
        raise UsageError(f"--env-kwargs or env_kwargs ({yml_name}): lspi_q1 needs q1_range (Q1 drawn per "
                         "episode, e.g. 'q1_range:(1e2,1e10)') and terminal_cost false (its costs are "
                         "relabelled per Q1 node)")
    _check_lspi_batch(algo, hp, steps, envs, yml_name)
    _check_replay_buffer(algo, hp, train_config, envs, yml_name)
    return {
        "algo": algo,
        "env_id": ENV_ID,
        "seed": 0 if seed is None else int(seed),
        "n_timesteps": steps,
        "n_envs": envs,
        "env_kwargs": env_kw,
        "eval_env_kwargs": eval_kw,
        "hyperparams": hp,
        "normalize": norm,
        "eval": {"freq": DEFAULT_EVAL_FREQ if eval_freq is None else int(eval_freq),
                 "episodes": DEFAULT_EVAL_EPISODES if eval_episodes is None else int(eval_episodes),
                 "seed": EVAL_SEED},
        "test": {"seeds": list(range(TEST_SEED, TEST_SEED + (DEFAULT_TEST_EPISODES if test_episodes is None
                                                              else int(test_episodes))))},
        "checkpoint_freq": DEFAULT_CHECKPOINT_FREQ if checkpoint_freq is None else int(checkpoint_freq),
        "keep_checkpoints": int(keep_checkpoints or 0),
        "hyperparams_file": yml_name,
    }


#: Keys a run's ``config.yml`` must hold, and their types.
_REQUIRED = {"algo": str, "n_timesteps": int, "n_envs": int, "seed": int, "env_kwargs": dict,
             "eval_env_kwargs": dict, "hyperparams": dict, "normalize": dict, "eval": dict, "test": dict}


def read_run_config(run_dir: str | Path) -> dict[str, Any]:
    """A run's ``config.yml``, checked enough to resume from it.

    Raises:
        UsageError: the file is missing, not YAML, or lacks (or has a wrong type for) a key.
    """
    path = Path(run_dir) / "config.yml"
    if not path.is_file():
        raise UsageError(f"--resume: {path} does not exist (not a run folder, or the run was killed before it "
                         "started: start it again without --resume)")
    with user_input("--resume"):
        cfg = read_yaml(path, "run configuration")
    if not isinstance(cfg, dict):
        raise UsageError(f"--resume: {path} is not a valid run configuration (not a mapping)")
    for key, typ in _REQUIRED.items():
        if not isinstance(cfg.get(key), typ) or isinstance(cfg.get(key), bool):
            raise UsageError(f"--resume: {path} is not a valid run configuration ({key!r} missing or not a "
                             f"{typ.__name__})")
    if cfg["algo"] not in ALGOS:
        raise UsageError(f"--resume: {path}: algo must be one of {ALGOS}, got {cfg['algo']!r}")
    return cfg


def dump_config(cfg: dict[str, Any]) -> str:
    """``cfg`` as YAML (the text of ``config.yml``)."""
    return yaml.safe_dump(to_jsonable(cfg), sort_keys=False)
