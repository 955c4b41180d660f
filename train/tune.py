"""Hyperparameter search with Optuna, pruned on the validation cost, with the trials run by
workers on Ray (the engine of :mod:`train.sweep`).

    ema-degradation tune --algo sac -o runs/tune_sac --trials 32 --workers 2 -n 50000 --eval-freq 10000
    ema-degradation train --algo sac --hyperparams-file runs/tune_sac/best.yml     # then train with the best

**Engine: Optuna alone, with a shared storage** (a ``JournalStorage`` file, ``<out>/study.journal``),
its workers started as Ray tasks (a local Ray in this process by default, ``--address`` for a
cluster). This is rl-baselines3-zoo's model (``--storage``, ``--study-name``, workers sharing a
study). Why not Ray Tune's ``OptunaSearch``: it puts Tune's trial runner, result folders,
checkpointing and schedulers on top of what a trial here already is, an ordinary training run in
its own run folder (:func:`train.rl.trainer.start_run`), and it would prune with Tune's
schedulers instead of Optuna's pruners. With a shared storage every worker asks the study for
its next trial itself, a killed search is resumed by running the command again (trials left
running by the dead workers are marked failed), more workers can join from any machine that sees
the file, and the study opens with Optuna's own tools (``optuna.load_study``, optuna-dashboard).

**Objective**: the best validation cost ``J`` (mean of ``J = Σ U_k`` over the validation episodes,
seeds ``20000…`` of the evaluation env) over the run's evaluations, minimised. Every evaluation
is reported to the trial (``trial.report(J, t)``) and the trial is pruned when the pruner says so
(``median``: Optuna's ``MedianPruner`` with the zoo's settings, 5 startup trials and a warm-up of a
third of the evaluations; ``none``). **The evaluation suite and the held-out test episodes are
never used**: trials run no test episodes (``test_episodes = 0``) and every seed a trial evaluates
is recorded (``seeds`` in ``tune.json``) so that this can be checked.

Samplers: ``tpe`` (Optuna's ``TPESampler``, the zoo's default, ``n_startup_trials`` 5,
``multivariate``) or ``random``, seeded with ``--seed`` plus the worker's index (with one worker
a search is reproducible; with several, which trial gets which draw depends on timing). Search
spaces: :mod:`train.rl.search_space`. Torch, OpenMP and BLAS: ``--threads`` (default 1) per worker.

Output folder: ``study.journal`` (the study), ``trials/trial_<n>/`` (each trial's run folder),
``tune.json`` (the command, the settings, every trial's state, value, parameters, seeds and run
folder), ``best.yml`` (the best trial's configuration as a hyperparameters file that both
``ema-degradation train`` and rl-baselines3-zoo train from), ``.lock`` (one search per folder at a time; workers on other machines join with the library's
:func:`tune_worker`). The folder must be new, empty, or one of the same study (same algorithm,
``--study-name`` and settings), which is then continued; any other folder is refused before
anything in it changes (:func:`check_tune_folder`).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ema_env import ENV_ID

from .errors import UsageError
from .io import RunLock, atomic_write_text, check_output_path, write_json
from .provenance import command_line, versions
from .ray_cluster import check_ray_request, start_ray
from .rl.run_config import EVAL_SEED, resolve_config

__all__ = ["TuneSpec", "SAMPLERS", "PRUNERS", "run_tune", "tune_worker", "study_summary", "check_tune_folder"]

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "none")
STUDY_FILE = "study.journal"


@dataclass
class TuneSpec:
    """A search: the algorithm, the task and the training budget of every trial.

    Attributes:
        algo: the algorithm (:data:`train.rl.algorithms.ALGOS`).
        trials: trials the study holds in all (completed, pruned or failed; a re-run adds the missing
            ones, and redoes those a killed search left running).
        env_kwargs, eval_env_kwargs: the task (``key:value`` mappings).
        hyperparams: fixed hyperparameters (not searched).
        timesteps, n_envs, eval_freq, eval_episodes: each trial's training (None: the defaults of
            ``train``); ``eval_freq`` sets how often the pruner is asked.
        seed: the trials' training seed, and the samplers' seed (plus the worker index).
        sampler, pruner: :data:`SAMPLERS`, :data:`PRUNERS`.
        hyperparams_file: a zoo-format file as the base (None: ``train/hyperparams/<algo>.yml``).
        study_name: the study's name in the storage (default ``<algo>``).
        threads: torch/BLAS threads per worker.
    """

    algo: str
    trials: int = 20
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    timesteps: int | None = None
    n_envs: int | None = None
    eval_freq: int | None = None
    eval_episodes: int | None = None
    seed: int = 0
    sampler: str = "tpe"
    pruner: str = "median"
    hyperparams_file: str | None = None
    study_name: str | None = None
    threads: int = 1

    @property
    def name(self) -> str:
        return self.study_name or self.algo

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def config(self, params: dict[str, Any]) -> dict[str, Any]:
        """The run configuration of a trial with the sampled ``params`` (UsageError if refused)."""
        return resolve_config(
            self.algo, hyperparams_file=self.hyperparams_file, hyperparams={**params, **self.hyperparams},
            env_kwargs=dict(self.env_kwargs), eval_env_kwargs=dict(self.eval_env_kwargs), timesteps=self.timesteps,
            seed=self.seed, n_envs=self.n_envs, eval_freq=self.eval_freq, eval_episodes=self.eval_episodes,
            test_episodes=0, checkpoint_freq=0)


def _optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise UsageError("tune needs Optuna (pip install 'optuna>=3.6')") from None
    return optuna


def _storage(out: Path) -> Any:
    optuna = _optuna()
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(out / STUDY_FILE)))


def _sampler(spec: TuneSpec, worker: int) -> Any:
    optuna = _optuna()
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.seed + worker)
    return optuna.samplers.TPESampler(n_startup_trials=5, multivariate=True, seed=spec.seed + worker)


def _pruner(spec: TuneSpec, n_evaluations: int) -> Any:
    optuna = _optuna()
    if spec.pruner == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=n_evaluations // 3)


def _n_evaluations(cfg: dict[str, Any]) -> int:
    freq = cfg["eval"]["freq"]
    return max(1, cfg["n_timesteps"] // freq) if freq > 0 else 1


def tune_worker(spec_dict: dict[str, Any], out: str, worker: int, n_trials: int | None = None) -> int:
    """One worker: asks the study in ``out`` for ``n_trials`` trials (default ``spec.trials``) and
    runs them (the body of a Ray task; callable without Ray). Returns the trials it ran."""
    from .rl.search_space import sample
    from .rl.trainer import configure_torch, start_run

    optuna = _optuna()
    spec = TuneSpec(**spec_dict)
    folder = Path(out)
    configure_torch(spec.threads)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    base = spec.config({})
    study = optuna.load_study(study_name=spec.name, storage=_storage(folder), sampler=_sampler(spec, worker),
                              pruner=_pruner(spec, _n_evaluations(base)))
    ran = 0

    def objective(trial: Any) -> float:
        nonlocal ran
        ran += 1
        params = sample(trial, spec.algo, spec.hyperparams)
        cfg = spec.config(params)  # a UsageError fails the trial (caught below), the search goes on
        run_dir = folder / "trials" / f"trial_{trial.number}"
        shutil.rmtree(run_dir, ignore_errors=True)  # a killed worker's leftovers (trial numbers are unique)
        seeds: list[int] = []
        trial.set_user_attr("run", f"trials/trial_{trial.number}")
        trial.set_user_attr("hyperparams", params)

        def on_eval(t: int, used: list[int], J: float) -> bool:
            seeds.extend(s for s in used if s not in seeds)
            trial.set_user_attr("seeds", list(seeds))
            trial.report(J, step=t)
            return bool(trial.should_prune())

        res = start_run(cfg, run_dir, threads=spec.threads, verbose=0, on_eval=on_eval,
                        command=f"ema-degradation tune (trial {trial.number} of study {spec.name})")
        if res.get("stopped"):
            raise optuna.TrialPruned()
        return float(res["best_eval"]["J_mean"])

    study.optimize(objective, n_trials=spec.trials if n_trials is None else n_trials, catch=(UsageError,))
    return ran


def _fail_stale(storage: Any, name: str) -> int:
    """Mark the study's RUNNING trials failed (their workers are dead: this search holds the
    folder's lock); returns how many."""
    from optuna.trial import TrialState

    study_id = storage.get_study_id_from_name(name)
    stale = [t for t in storage.get_all_trials(study_id, deepcopy=False) if t.state == TrialState.RUNNING]
    for t in stale:
        trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, t.number)
        storage.set_trial_user_attr(trial_id, "stale", True)
        storage.set_trial_state_values(trial_id, state=TrialState.FAIL)
    return len(stale)


def _held(storage: Any, name: str) -> int:
    """Trials that count towards ``--trials``: all but those a killed search left behind."""
    study_id = storage.get_study_id_from_name(name)
    return sum(not t.user_attrs.get("stale") for t in storage.get_all_trials(study_id, deepcopy=False))


def study_summary(out: str | Path, name: str) -> dict[str, Any]:
    """Every trial of the study in ``out``: number, state, value, parameters, seeds, run folder; and
    the best trial (None if none completed)."""
    optuna = _optuna()
    study = optuna.load_study(study_name=name, storage=_storage(Path(out)))
    trials = [{"number": t.number, "state": t.state.name, "value": t.value, "params": t.params,
               "hyperparams": t.user_attrs.get("hyperparams"), "seeds": t.user_attrs.get("seeds", []),
               "run": t.user_attrs.get("run"), "last_step": t.last_step} for t in study.trials]
    done = [t for t in trials if t["state"] == "COMPLETE"]
    best = min(done, key=lambda t: t["value"]) if done else None
    return {"trials": trials, "best": best,
            "counts": {s: sum(t["state"] == s for t in trials) for s in ("COMPLETE", "PRUNED", "FAIL", "RUNNING")}}


def _settings(spec: TuneSpec) -> dict[str, Any]:
    """What defines a study (everything of ``spec`` but ``trials``), as its storage records it."""
    return yaml.safe_load(yaml.safe_dump({k: v for k, v in spec.as_dict().items() if k != "trials"}))


def check_tune_folder(spec: TuneSpec, out: Path) -> None:
    """``out`` may receive the search ``spec``: it does not exist, is empty (or holds only a lock,
    or a journal without a study), or holds the same study (one study named ``spec.name`` in ``study.journal``, with the same
    settings: algorithm, task, fixed hyperparameters, base file, budget, sampler, pruner, seed),
    which is then continued. Nothing is written.

    Raises:
        UsageError: naming ``--out``: the folder holds other files, another study (another
            algorithm or ``--study-name``), or the same study with other settings (the keys named).
    """
    if not out.exists():
        return
    names = {p.name for p in out.iterdir()}
    if not names - {RunLock.NAME}:
        return
    if not (out / STUDY_FILE).is_file():
        raise UsageError(f"--out: {out} is not empty and holds no tune study ({STUDY_FILE} missing): tune writes "
                         "into a new or empty folder, or continues its own study there; choose another --out")
    studies = _storage(out).get_all_studies()
    if not studies and not names - {RunLock.NAME, STUDY_FILE}:
        return  # a search killed before its study was created
    found = sorted(s.study_name for s in studies)
    this = f"--algo {spec.algo}" + (f", --study-name {spec.study_name}" if spec.study_name else "")
    if found != [spec.name]:
        held = ", ".join(f"{s.study_name!r} (--algo {(s.user_attrs.get('settings') or {}).get('algo', '?')})"
                         for s in studies) or "no study"
        raise UsageError(f"--out: {out} holds the tune study {held}, not {spec.name!r} ({this}); choose "
                         "another --out, or give the same --algo and --study-name to continue it")
    stored = studies[0].user_attrs.get("settings")
    settings = _settings(spec)
    if stored is not None and stored != settings:
        differ = sorted(k for k in set(settings) | set(stored) if stored.get(k) != settings.get(k))
        raise UsageError(f"--out: {out} holds the study {spec.name!r} with other settings ({', '.join(differ)} "
                         "differ): choose another --out, or run with the same settings to continue it")


def run_tune(spec: TuneSpec, out: str | Path, *, workers: int = 1, address: str | None = None,
             num_cpus: int | None = None, command: str | None = None, log: Any = print) -> dict[str, Any]:
    """Run (or resume) the search ``spec`` in ``out`` with ``workers`` Ray tasks; returns
    ``tune.json``'s content and writes ``best.yml``.

    Raises:
        UsageError: the base configuration is refused, ``out`` holds a study of other settings,
            Ray or Optuna unavailable; :class:`train.io.RunLocked` if another search holds ``out``.
    """
    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if not 1 <= spec.trials:
        raise UsageError(f"--trials must be >= 1, got {spec.trials}")
    if spec.sampler not in SAMPLERS or spec.pruner not in PRUNERS:
        raise UsageError(f"--sampler must be one of {SAMPLERS} and --pruner one of {PRUNERS}")
    base = spec.config({})
    if base["eval"]["seed"] != EVAL_SEED:  # (a guard: trials evaluate on validation seeds only)
        raise AssertionError("trials must be evaluated on the validation seeds")
    out = check_output_path(out, "--out")
    check_ray_request(address, num_cpus)
    check_tune_folder(spec, out)
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        check_tune_folder(spec, out)  # again under the lock: another search may have started meanwhile
        storage = _storage(out)
        study = optuna.create_study(study_name=spec.name, storage=storage, direction="minimize", load_if_exists=True)
        if study.user_attrs.get("settings") is None:
            study.set_user_attr("settings", _settings(spec))
        stale = _fail_stale(storage, spec.name)
        if stale:
            log(f"tune: {stale} trial(s) left running by a killed search marked failed")
        remaining = max(0, spec.trials - _held(storage, spec.name))
        n_workers = min(workers, remaining)
        share = [remaining // n_workers + (w < remaining % n_workers) for w in range(n_workers)] if n_workers else []
        log(f"tune: {spec.algo}, {spec.trials} trials ({remaining} to run), {n_workers} worker(s), "
            f"{base['n_timesteps']} timesteps per trial, validation seeds {base['eval']['seed']}–"
            f"{base['eval']['seed'] + base['eval']['episodes'] - 1} → {out}")
        if n_workers:
            started = start_ray(address, num_cpus, threads=spec.threads)
            try:
                import ray

                task = ray.remote(num_cpus=1, max_retries=0)(tune_worker)
                ray.get([task.remote(spec.as_dict(), os.path.abspath(out), w, share[w]) for w in range(n_workers)])
            finally:
                if started:
                    ray.shutdown()
        summary = study_summary(out, spec.name)
        record = {"command": command if command is not None else command_line(), "spec": spec.as_dict(),
                  "workers": n_workers, "versions": versions(), "storage": STUDY_FILE, **summary}
        write_json(out / "tune.json", record, indent=2)
        best = summary["best"]
        if best is not None:
            from .rl.run_config import read_run_config

            cfg = read_run_config(out / best["run"])
            entry = {**cfg["hyperparams"], "n_envs": cfg["n_envs"], "n_timesteps": cfg["n_timesteps"],
                     "env_kwargs": cfg["env_kwargs"]}
            extra = {k: v for k, v in cfg["eval_env_kwargs"].items() if cfg["env_kwargs"].get(k, object()) != v}
            if extra:
                entry["eval_env_kwargs"] = extra
            head = (f"# The best of {summary['counts']['COMPLETE']} completed trials of `{record['command']}`:\n"
                    f"# trial {best['number']}, best validation J = {best['value']:.6g} (seeds "
                    f"{min(best['seeds'])}–{max(best['seeds'])}). See tune.json.\n")
            from .rl.hyperparams import zoo_file  # rl-baselines3-zoo trains from best.yml too

            atomic_write_text(out / "best.yml", head + yaml.safe_dump(zoo_file(entry, ENV_ID), sort_keys=False))
            log(f"tune: best trial {best['number']}: J = {best['value']:.6g} → {out / 'best.yml'}")
        counts = summary["counts"]
        log("tune: " + ", ".join(f"{v} {k.lower()}" for k, v in counts.items() if v))
        return record
