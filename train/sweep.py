"""Sweeps: a grid of ordinary ``ema-degradation train`` runs executed as Ray tasks, resumable,
then aggregated with :mod:`train.report`.

    ema-degradation sweep --algo sac td3 --seeds 0 1 2 3 4 --grid thermal_model:linear,abs -o runs/sweep
    ema-degradation sweep ... --address auto          # join a running Ray cluster instead

The grid is algorithms × seeds × the product of the ``--grid`` env kwargs (each ``key:v1,v2``),
over fixed ``--env-kwargs``/``--hyperparams`` and training flags. Each point is one run, named
``<algo>[_<key>=<value>…]_s<seed>``, trained by ``python -m train train … -o <out>/runs/<name>``
in a subprocess of a Ray task (``num_cpus`` per task, default 1; torch, OpenMP and BLAS pinned to
``--threads`` threads, default 1, the fastest for SB3's small networks). Ray: a local Ray started
in this process by default (nothing to install or start but the Python package; ``--num-cpus``
CPUs, default all), or ``--address`` to join a cluster (the output folder must then be on storage
every node sees at the same path, and the task's working folder is this one's). ``--address`` is
tried before anything is written (a TCP connection, 2 s), and ``--cpus-per-run`` must fit
``--num-cpus`` (or this machine's CPUs; a cluster's, once connected).

Resumable. Before anything is submitted every run is configured and checked
(:func:`train.rl.run_config.resolve_config`: bad hyperparameters are refused before Ray starts),
and its folder tells its state:

- ``done``: ``metrics.json`` at the requested timesteps: skipped;
- ``resume``: ``config.yml`` written (the run started, then was killed or stopped): ``train
  --resume`` continues it from its latest complete checkpoint (raising ``-n`` extends it);
- ``new``: no folder, or an empty one.

A run whose folder was configured differently (another algorithm, seed, env kwargs,
hyperparameters…) is refused with the differing keys: choose another ``--out``. Re-running the
same command after a crash or a kill therefore finishes the sweep and repeats no finished work.

Output folder (``--out``): ``sweep.json`` (the command, the grid, every run's state, exit status,
wall time and log; rewritten atomically as runs finish), ``runs/<name>/`` (run folders),
``logs/<name>.log`` (each run's output, appended on resume), ``report/`` (``report.json``,
``report.md``: :func:`train.report.report` over the runs on ``--report-suite``, unless
``--no-report``), ``.lock`` (one sweep per folder at a time).
"""

from __future__ import annotations

import ctypes
import itertools
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import UsageError
from .io import RunLock, StagedDir, atomic_write_text, check_output_path, read_yaml, write_json
from .provenance import command_line, portable_path, versions
from .ray_cluster import THREAD_VARIABLES, check_ray_request, start_ray

__all__ = ["SweepRun", "SweepSpec", "SweepFailed", "expand", "resolve", "run_state", "execute", "run_sweep",
           "parse_grid"]

#: The configuration keys a resumed run must share with the sweep's (``n_timesteps`` may grow).
_SAME_KEYS = ("algo", "seed", "n_envs", "env_kwargs", "eval_env_kwargs", "hyperparams", "normalize", "eval",
              "test", "checkpoint_freq", "keep_checkpoints")


# ---------------------------------------------------------------------------------------- grid
def _split_top_level(text: str) -> list[str]:
    """``"a,(1, 2),[3]"`` → ``["a", "(1, 2)", "[3]"]``: commas outside brackets and quotes."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_grid(items: Sequence[str] | None, flag: str = "--grid") -> dict[str, list[Any]]:
    """``["thermal_model:linear,abs", "q1_range:(1e2,1e10),(1e8,1e8)"]`` → a mapping key → values.

    Each item is ``key:values`` (or ``key=values``): a Python list literal (``[1e2, 1e8]``) or
    comma-separated values, each a Python literal or a bare word (a string). Raises UsageError,
    naming ``flag``, for a missing separator, a key that is not a name, an empty value, a key
    given twice or a value repeated.
    """
    from .cli.options import parse_value

    out: dict[str, list[Any]] = {}
    for item in items or ():
        cuts = [i for i in (item.find(":"), item.find("=")) if i >= 0]
        if not cuts:
            raise UsageError(f"{flag}: expected key:value1,value2 (or key=...), got {item!r}")
        key, text = item[: min(cuts)].strip(), item[min(cuts) + 1 :].strip()
        if not key.isidentifier():
            raise UsageError(f"{flag}: {key!r} in {item!r} is not a valid name")
        if key in out:
            raise UsageError(f"{flag}: {key!r} is given twice")
        whole = parse_value(text)
        if isinstance(whole, list):
            values = whole
        else:
            if text.startswith("[") and text.endswith("]"):
                text = text[1:-1]
            values = [parse_value(v) for v in _split_top_level(text)]
        if not values or any(v == "" for v in values):
            raise UsageError(f"{flag}: no value (or an empty one) for {key!r} in {item!r}")
        if len({repr(v) for v in values}) != len(values):
            raise UsageError(f"{flag}: a value of {key!r} is repeated in {item!r}")
        out[key] = values
    return out


def _tag(value: Any) -> str:
    """A folder-name-safe rendering of a grid value."""
    if isinstance(value, (list, tuple)):
        return "_".join(_tag(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return re.sub(r"[^A-Za-z0-9.+-]", "-", str(value))


@dataclass(frozen=True)
class SweepRun:
    """One point of the grid: a run folder name, its algorithm, seed and grid env kwargs, and the
    ``train`` arguments (without ``-o``) that configure it."""

    name: str
    algo: str
    seed: int
    grid_point: dict[str, Any]
    train_args: tuple[str, ...]


@dataclass
class SweepSpec:
    """A sweep: the grid and the flags every run shares.

    Attributes:
        algos, seeds: the grid's algorithms and seeds.
        grid: env kwargs swept (key → values), in the grid's product.
        env_kwargs, eval_env_kwargs, hyperparams: fixed overrides (``key:value`` mappings).
        timesteps, n_envs, eval_freq, eval_episodes, test_episodes, checkpoint_freq,
            keep_checkpoints: the ``train`` flags (None: the run's default).
        hyperparams_dir: a folder of ``<algo>.yml`` files (None: ``train/hyperparams``).
        threads: torch threads per run (and BLAS/OpenMP threads of its process).
    """

    algos: list[str]
    seeds: list[int] = field(default_factory=lambda: [0])
    grid: dict[str, list[Any]] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    timesteps: int | None = None
    n_envs: int | None = None
    eval_freq: int | None = None
    eval_episodes: int | None = None
    test_episodes: int | None = None
    checkpoint_freq: int | None = None
    keep_checkpoints: int | None = None
    hyperparams_dir: str | None = None
    threads: int = 1

    def hyperparams_file(self, algo: str) -> str | None:
        return None if self.hyperparams_dir is None else str(Path(self.hyperparams_dir) / f"{algo}.yml")

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _kv_args(flag: str, mapping: dict[str, Any]) -> list[str]:
    return [flag, *(f"{k}:{v!r}" for k, v in mapping.items())] if mapping else []


def expand(spec: SweepSpec) -> list[SweepRun]:
    """The grid's runs, algorithms outermost, seeds innermost (names unique).

    Raises:
        UsageError: an env kwarg both fixed (``--env-kwargs``) and swept (``--grid``), or a name
            given twice.
    """
    both = sorted(set(spec.grid) & set(spec.env_kwargs))
    if both:
        raise UsageError(f"--grid and --env-kwargs both set {both}: sweep a key or fix it, not both")
    if len(set(spec.algos)) != len(spec.algos) or len(set(spec.seeds)) != len(spec.seeds):
        raise UsageError("--algo and --seeds: each value once")
    keys = list(spec.grid)
    runs = []
    for algo in spec.algos:
        for values in itertools.product(*(spec.grid[k] for k in keys)):
            point = dict(zip(keys, values))
            for seed in spec.seeds:
                name = "_".join([algo, *(f"{k}={_tag(v)}" for k, v in point.items()), f"s{seed}"])
                args = ["train", "--algo", algo, "--seed", str(seed), "--threads", str(spec.threads)]
                args += _kv_args("--env-kwargs", {**spec.env_kwargs, **point})
                args += _kv_args("--eval-env-kwargs", spec.eval_env_kwargs)
                args += _kv_args("--hyperparams", spec.hyperparams)
                if spec.hyperparams_dir is not None:
                    args += ["--hyperparams-file", spec.hyperparams_file(algo)]
                for flag, value in (("-n", spec.timesteps), ("--n-envs", spec.n_envs),
                                    ("--eval-freq", spec.eval_freq), ("--eval-episodes", spec.eval_episodes),
                                    ("--test-episodes", spec.test_episodes),
                                    ("--checkpoint-freq", spec.checkpoint_freq),
                                    ("--keep-checkpoints", spec.keep_checkpoints)):
                    if value is not None:
                        args += [flag, str(value)]
                runs.append(SweepRun(name, algo, seed, point, tuple(args)))
    names = [r.name for r in runs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"--grid: values that name the same run folder {dup}; give distinct values")
    return runs


def resolve(spec: SweepSpec, run: SweepRun) -> dict[str, Any]:
    """The run's configuration as ``train`` resolves it (UsageError naming the run)."""
    from .rl.run_config import resolve_config

    try:
        return resolve_config(
            run.algo, hyperparams_file=spec.hyperparams_file(run.algo), hyperparams=dict(spec.hyperparams),
            env_kwargs={**spec.env_kwargs, **run.grid_point}, eval_env_kwargs=dict(spec.eval_env_kwargs),
            timesteps=spec.timesteps, seed=run.seed, n_envs=spec.n_envs, eval_freq=spec.eval_freq,
            eval_episodes=spec.eval_episodes, test_episodes=spec.test_episodes,
            checkpoint_freq=spec.checkpoint_freq, keep_checkpoints=spec.keep_checkpoints)
    except UsageError as exc:
        raise UsageError(f"run {run.name}: {exc}") from None


# ---------------------------------------------------------------------------------------- state
def _plain(obj: Any) -> Any:
    """``obj`` as ``config.yml`` stores it (tuples become lists, numpy scalars numbers)."""
    from .rl.run_config import dump_config

    return yaml.safe_load(dump_config({"x": obj}))["x"]


def run_state(run_dir: Path, cfg: dict[str, Any]) -> str:
    """``"done"``, ``"resume"`` or ``"new"`` for the run configured by ``cfg`` in ``run_dir``.

    Raises:
        UsageError: the folder holds another run (the differing keys named), a run that has
            done more timesteps than requested, or files that are not a run's.
    """
    from .io import RunLock as _Lock
    from .rl.trainer import read_metrics

    if not run_dir.exists():
        return "new"
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir} exists and is not a folder")
    config = run_dir / "config.yml"
    if not config.exists():
        if any(p.name != _Lock.NAME for p in run_dir.iterdir()):
            raise UsageError(f"{run_dir} holds files but no run (no config.yml): move them or choose another --out")
        return "new"
    stored = read_yaml(config, "run configuration")
    if not isinstance(stored, dict):
        raise UsageError(f"{config} is damaged (not a mapping)")
    differ = [k for k in _SAME_KEYS if _plain(cfg.get(k)) != stored.get(k)]
    if differ:
        raise UsageError(f"{run_dir} holds a run configured differently ({', '.join(differ)} differ from this "
                         "sweep's): choose another --out, or remove the run")
    done = read_metrics(run_dir)
    finished = int(done.get("timesteps", 0)) if done else 0
    if done is not None and finished >= cfg["n_timesteps"]:
        return "done"
    return "resume"


# ---------------------------------------------------------------------------------------- tasks
def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the training subprocess gets SIGKILL when the Ray worker that started it dies."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def execute(argv: Sequence[str], cwd: str, log: str, threads: int = 1) -> dict[str, Any]:
    """Run ``python -m train <argv>`` in ``cwd`` with its output appended to ``log`` and the math
    libraries pinned to ``threads`` threads; returns ``{"returncode", "wall_s", "host", "pid"}``.
    (The body of a sweep's Ray task; callable without Ray.)"""
    import socket

    env = dict(os.environ)
    env.update({v: str(threads) for v in THREAD_VARIABLES})
    env["PYTHONUNBUFFERED"] = "1"
    t0 = time.perf_counter()
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", encoding="utf-8") as out:
        out.write(f"\n$ python -m train {' '.join(argv)}\n")
        out.flush()
        proc = subprocess.Popen([sys.executable, "-m", "train", *argv], cwd=cwd, env=env, stdout=out,
                                stderr=subprocess.STDOUT, preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        rc = proc.wait()
    return {"returncode": rc, "wall_s": time.perf_counter() - t0, "host": socket.gethostname(), "pid": proc.pid}


def run_sweep(spec: SweepSpec, out: str | Path, *, address: str | None = None, num_cpus: int | None = None,
              cpus_per_run: float = 1.0, report_suite: str | None = "default", report_horizon: int | None = None,
              command: str | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the sweep ``spec`` in ``out`` (see the module docstring); returns ``sweep.json``'s content.
    ``report_suite=None``: no report.

    Raises:
        UsageError: a bad ``--out`` path, Ray flags refused
            (:func:`train.ray_cluster.check_ray_request`), a run that cannot be configured, a run
            folder that holds another run, Ray unavailable; :class:`train.io.RunLocked` if another sweep holds ``out``.
        SweepFailed: some runs failed (the others finished; re-running resumes the failed ones).
    """
    out = check_output_path(out, "--out")
    check_ray_request(address, num_cpus, cpus_per_run)
    runs = expand(spec)
    configs = {r.name: resolve(spec, r) for r in runs}
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        states = {r.name: run_state(out / "runs" / r.name, configs[r.name]) for r in runs}
        record: dict[str, Any] = {
            "command": command if command is not None else command_line(),
            "spec": spec.as_dict(),
            "ray": {"address": address, "num_cpus": num_cpus, "cpus_per_run": cpus_per_run},
            "versions": versions(),
            "runs": {r.name: {"path": f"runs/{r.name}", "log": f"logs/{r.name}.log", "state": states[r.name],
                              "algo": r.algo, "seed": r.seed, "grid": r.grid_point, "status": "pending"}
                     for r in runs},
        }
        todo = [r for r in runs if states[r.name] != "done"]
        for r in runs:
            if states[r.name] == "done":
                record["runs"][r.name]["status"] = "skipped (finished)"
        write_json(out / "sweep.json", record, indent=2)
        log(f"sweep: {len(runs)} runs, {len(runs) - len(todo)} finished, "
            f"{sum(states[r.name] == 'resume' for r in todo)} to resume, "
            f"{sum(states[r.name] == 'new' for r in todo)} new → {out}")
        failed: list[str] = []
        if todo:
            failed = _execute_all(spec, out, todo, states, configs, record, address, num_cpus, cpus_per_run, log)
        if failed:
            raise SweepFailed(failed, out)
        if report_suite is not None:
            _aggregate(out, [out / "runs" / r.name for r in runs], report_suite, report_horizon, log)
            record["report"] = "report/report.md"
            write_json(out / "sweep.json", record, indent=2)
        return record


class SweepFailed(RuntimeError):
    """Some runs of a sweep exited with an error (their logs named); the command exits with 1."""

    def __init__(self, names: list[str], out: Path) -> None:
        logs = ", ".join(portable_path(out / "logs" / f"{n}.log") for n in names)
        super().__init__(f"{len(names)} run(s) failed: {', '.join(names)} (logs: {logs}); the others are "
                         "complete. Re-run the same command to resume the failed runs")
        self.names = names


def _execute_all(spec: SweepSpec, out: Path, todo: list[SweepRun], states: dict[str, str],
                 configs: dict[str, dict[str, Any]], record: dict[str, Any], address: str | None,
                 num_cpus: int | None, cpus_per_run: float, log: Callable[[str], None]) -> list[str]:
    import ray

    started = start_ray(address, num_cpus, threads=spec.threads, cpus_per_run=cpus_per_run)
    try:
        task = ray.remote(num_cpus=cpus_per_run, max_retries=0)(execute)
        cwd = os.getcwd()
        pending = {}
        for r in todo:
            run_dir = os.path.relpath(out / "runs" / r.name, cwd)
            if states[r.name] == "resume":
                argv = ["train", "--resume", "-o", run_dir, "-n", str(configs[r.name]["n_timesteps"]),
                        "--threads", str(spec.threads)]
            else:
                argv = [*r.train_args, "-o", run_dir]
            ref = task.remote(argv, cwd, str(out / "logs" / f"{r.name}.log"), spec.threads)
            pending[ref] = r
            record["runs"][r.name]["status"] = "submitted"
        failed: list[str] = []
        n_done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            r = pending.pop(ready[0])
            try:
                res = ray.get(ready[0])
            except ray.exceptions.RayError as exc:  # the worker died (node lost, OOM kill)
                res = {"returncode": None, "error": f"{type(exc).__name__}: {exc}"}
            n_done += 1
            ok = res.get("returncode") == 0
            entry = record["runs"][r.name]
            entry.update(status="finished" if ok else "failed", **res)
            if not ok:
                failed.append(r.name)
            log(f"[{n_done}/{len(todo)}] {r.name}: {'finished' if ok else 'FAILED (exit ' + str(res.get('returncode')) + ')'}"
                f" in {res.get('wall_s', float('nan')):.0f} s")
            write_json(out / "sweep.json", record, indent=2)
        return failed
    finally:
        if started:
            ray.shutdown()


def _aggregate(out: Path, run_dirs: list[Path], suite: str, horizon: int | None, log: Callable[[str], None]) -> None:
    from .report import report, to_markdown

    log(f"sweep: aggregating {len(run_dirs)} runs on the {suite!r} suite (train.report)")
    with StagedDir(out / "report", "--out", command="sweep report", legacy=("report.json", "report.md")) as stage:
        rep = report(run_dirs, suite, horizon, progress=False)
        rep["command"] = command_line()
        write_json(stage.path / "report.json", rep)
        atomic_write_text(stage.path / "report.md", to_markdown(rep) + "\n")
        stage.commit()
