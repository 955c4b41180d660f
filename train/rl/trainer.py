"""Training a Stable-Baselines3 agent on ``EMADegradation-v0`` in a run folder: fresh, or resumed
from its latest checkpoint after a kill, in the conventions of rl-baselines3-zoo.

Training env: the batched ``ema_env.sb3.make_sb3_vec_env(n_envs, seed, **env_kwargs)`` (under
:class:`~train.rl.wrappers.CommonEpisodes` with ``common_episodes``, under
:class:`~train.rl.residual.ResidualAction` for a residual algorithm) in ``VecMonitor`` (and
:class:`~train.rl.wrappers.ScaledReward` if configured)
and ``VecNormalize`` (observations; rewards too, with the algorithm's ``gamma``). Validation: the policy on raw
observations through the frozen normalisation, one episode per seed of ``eval_env_kwargs``
(seeds ``20000…``), every ``eval_freq`` steps, through the project's rollout engine
(:func:`train.evaluation.simulate`, the same that ``compare`` uses); the best model is kept. A
residual agent is also validated before training (at 0 steps: its zero residual is its base
controller), so the best model is never worse than the base on the validation episodes. At
the end the held-out seeds ``10000…`` for the final and the best model. ``J = −return`` is the
paper's cost ``Σ U_k``.

Run folder, every file written atomically:

- ``config.yml``: the run configuration (:mod:`train.rl.run_config`), command as typed, versions
- ``model.zip``, ``vecnormalize.pkl``: the final agent (with ``config.yml`` an agent folder for
  :func:`train.rl.agents.load_agent`); ``best/``: the best evaluated agent (same three files)
- ``evaluations.npz``: ``timesteps``, ``results`` (episode returns), ``ep_lengths`` (as SB3's EvalCallback)
- ``checkpoints/``: ``model_<t>_steps.zip``, ``vecnormalize_<t>_steps.pkl``, for SAC/TD3 the latest
  ``replay_buffer_<t>_steps.pkl``, and ``manifest.json`` naming the latest complete checkpoint
  (written last, atomically: a run killed at any moment resumes from a complete checkpoint)
- ``metrics.json``: timesteps, wall time, speed, final and best evaluations (``J``), resumes
- ``.lock``: held (``flock``) while a training runs in the folder (:class:`train.io.RunLock`), so a
  second training of the same folder is refused at once.

Checkpoints and evaluations are taken between rollouts (:class:`~train.rl.callbacks.BoundaryCallback`).
The same seed on the same machine gives the same run (CPU, ``threads=1``, deterministic torch
algorithms).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ema_env import ENV_ID
from ema_env.config import make_config

from ..errors import UsageError
from ..evaluation.rollout import simulate
from ..io import RunLock, atomic_save, atomic_write_text, write_json
from ..provenance import command_line, versions
from .agents import FINGERPRINT_KEY, TrainedAgent, load_normalizer, normalizer_fingerprint
from .algorithms import OFF_POLICY, RESIDUAL, algorithm_class
from .callbacks import BoundaryCallback, CommonEpisodesCallback
from .hyperparams import algo_kwargs, reward_scaling
from .residual import ResidualAction, ResidualSettings
from .run_config import dump_config, now, read_run_config
from .wrappers import CommonEpisodes, ScaledReward

__all__ = ["Trainer", "start_run", "resume_run", "configure_torch", "read_manifest", "read_metrics"]


class _StopTraining(Exception):
    """Raised from a callback to stop training when ``on_eval`` asks to."""


#: ``on_eval(timestep, validation seeds, mean validation J) -> stop?`` (:func:`start_run`).
EvalHook = Callable[[int, list[int], float], bool]


def _log(msg: str) -> None:
    print(msg, flush=True)


def _read_json(path: Path, what: str) -> dict[str, Any] | None:
    """The JSON mapping in ``path`` (None if absent); UsageError if it is not one."""
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path} ({what}) is damaged ({type(exc).__name__}); the run cannot be resumed from it "
                         "(start a new run, or restore the file)") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path} ({what}) is damaged (not a JSON object)")
    return data


def read_manifest(run_dir: str | Path) -> dict[str, Any] | None:
    """The checkpoint manifest of a run (None before its first checkpoint), checked."""
    path = Path(run_dir) / "checkpoints" / "manifest.json"
    m = _read_json(path, "checkpoint manifest")
    if m is None:
        return None
    for key in ("timesteps", "model", "vecnormalize", "evaluations"):
        if key not in m:
            raise UsageError(f"{path} (checkpoint manifest) is damaged (no {key!r})")
    for key in ("model", "vecnormalize", "replay_buffer"):
        if m.get(key) and not (path.parent / m[key]).is_file():
            raise UsageError(f"{path} names {m[key]}, which is missing: the run cannot be resumed")
    return m


def read_metrics(run_dir: str | Path) -> dict[str, Any] | None:
    """A run's ``metrics.json`` (None if the run has not finished), checked."""
    return _read_json(Path(run_dir) / "metrics.json", "metrics of a finished run")


def _stats(returns: np.ndarray) -> dict[str, Any]:
    """Summary of evaluation returns (``J = −return``)."""
    return {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
            "J_mean": float(-returns.mean()), "J_std": float(returns.std()), "J": [float(-r) for r in returns]}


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


class Trainer:
    """One training run in ``run_dir`` (fresh or resumed from its latest checkpoint)."""

    #: Evaluation configurations are built once per run.
    _eval_config = None

    def __init__(self, cfg: dict[str, Any], run_dir: Path, device: str = "cpu",
                 tensorboard: str | None = None, progress: bool = False, verbose: int = 1,
                 on_eval: EvalHook | None = None) -> None:
        self.cfg = cfg
        self.on_eval = on_eval
        self.stopped = False  # on_eval asked to stop (a pruned trial)
        self._learning = False
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.device = device
        self.tensorboard = tensorboard
        self.progress = progress
        self.verbose = verbose
        self.algo = cfg["algo"]
        self.off_policy = self.algo in OFF_POLICY
        self.model: Any = None
        self.train_env: Any = None  # what the model learns on (VecNormalize, or VecFrameStack over it)
        self.common_episodes: CommonEpisodes | None = None  # ARS's common random numbers
        self.normalizer: Any = None  # the VecNormalize (its statistics are saved with the model)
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
        from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor, VecNormalize

        from ema_env.sb3 import make_sb3_vec_env

        hp = self.cfg["hyperparams"]
        venv = make_sb3_vec_env(n_envs=self.cfg["n_envs"], seed=seed, **self.cfg["env_kwargs"])
        config = venv.config
        # ARS with one candidate per row (BatchedARS): every row the same episodes
        shared = self.cfg["n_envs"] > 1
        self.common_episodes = CommonEpisodes(venv, shared_rows=shared) if hp.get("common_episodes") else None
        if self.common_episodes is not None:  # ARS with common random numbers
            venv = self.common_episodes
        if self.algo in RESIDUAL:  # the agent's action is added to a base controller's
            base, scale, base_preview = ResidualSettings.from_hyperparams(hp, config.preview_steps)
            venv = ResidualAction(venv, config, base, scale, base_preview)
        venv = VecMonitor(venv)
        if hp.get("reward_scale") is not None or hp.get("reward_clip") is not None:
            venv = ScaledReward(venv, *reward_scaling(hp.get("reward_scale"), hp.get("reward_clip")))
        stack = int(hp.get("frame_stack", 1))
        if stack > 1:  # stack, then normalise: SAC/TD3 store VecNormalize's original (stacked) observations
            venv = VecFrameStack(venv, stack)
        return VecNormalize(venv, training=True, **self.cfg["normalize"]) if normalize else venv

    def _set_envs(self, normalizer: Any) -> None:
        """The VecNormalize the model learns on (over a ``VecFrameStack`` with ``frame_stack``)."""
        self.normalizer = normalizer
        self.train_env = normalizer

    def build_fresh(self) -> None:
        """A new model (raises UsageError if the hyperparameters are rejected)."""
        cls = algorithm_class(self.algo)
        seed = self.cfg["seed"]
        self._set_envs(self._make_train_env(seed))
        policy, kwargs = algo_kwargs(self.algo, self.cfg["hyperparams"])
        try:
            self.model = cls(policy, self.train_env, seed=seed, device=self.device, verbose=self.verbose,
                             tensorboard_log=self.tensorboard, **kwargs)
        except (TypeError, ValueError, AssertionError, KeyError) as exc:
            raise UsageError(f"invalid hyperparameters for {self.algo} ({self.cfg['hyperparams_file']} / "
                             f"--hyperparams): {exc}") from None
        self.segments = [{"start": 0, "resumed_from": None}]

    def build_resumed(self, manifest: dict[str, Any]) -> None:
        """Model, statistics and (SAC/TD3) replay buffer of the checkpoint ``manifest`` names."""
        from stable_baselines3.common.vec_env import VecNormalize

        t = int(manifest["timesteps"])
        ck = self.ckpt_dir
        try:
            env = VecNormalize.load(str(ck / manifest["vecnormalize"]), self._make_train_env(None, normalize=False))
            env.training = True
            env.norm_reward = bool(self.cfg["normalize"]["norm_reward"])
            self._set_envs(env)
            self.model = algorithm_class(self.algo).load(ck / manifest["model"], env=self.train_env,
                                                         device=self.device)
            if self.off_policy:
                self.model.load_replay_buffer(ck / manifest["replay_buffer"])
        except Exception as exc:  # noqa: BLE001 - a damaged zip/pickle raises almost anything
            raise UsageError(f"{ck}: the checkpoint at {t} timesteps is damaged ({type(exc).__name__}: {exc}); "
                             "the run cannot be resumed from it") from None
        self.model.verbose = self.verbose
        self.model.tensorboard_log = self.tensorboard
        if self.model.num_timesteps != t:
            raise RuntimeError(f"checkpoint {manifest['model']} holds {self.model.num_timesteps} timesteps, "
                               f"the manifest says {t}")
        self.model.set_random_seed(_derived_seed(self.cfg["seed"], t))
        segment: dict[str, Any] = {"start": t, "resumed_from": t}
        if self.off_policy:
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
        best_dir.mkdir(parents=True, exist_ok=True)
        self._write_agent_config(best_dir, None)  # a stale fingerprint goes before the files change
        _copy_file(self.ckpt_dir / self.best["model"], best_dir / "model.zip")
        _copy_file(self.ckpt_dir / self.best["vecnormalize"], best_dir / "vecnormalize.pkl")
        self._write_agent_config(best_dir, load_normalizer(best_dir / "vecnormalize.pkl"))
        write_json(best_dir / "best.json", self.best, indent=2)

    def _write_agent_config(self, folder: Path, normalizer: Any) -> None:
        """``folder/config.yml``: the run configuration with the fingerprint of ``normalizer`` (the
        statistics of ``folder/vecnormalize.pkl``; None: without a fingerprint)."""
        cfg = {k: v for k, v in self.cfg.items() if k != FINGERPRINT_KEY}
        if normalizer is not None:
            cfg[FINGERPRINT_KEY] = normalizer_fingerprint(normalizer)
        atomic_write_text(folder / "config.yml", dump_config(cfg))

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
        return TrainedAgent(self.model, self.normalizer, self.cfg, name=self.run_dir.name, path=self.run_dir)

    def evaluate(self, seeds: Sequence[int], agent: TrainedAgent | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Returns and lengths of one episode per seed of the evaluation env (the rollout engine)."""
        if self._eval_config is None:
            self._eval_config = make_config(**self.cfg["eval_env_kwargs"])
        seeds = [int(s) for s in seeds]
        episodes = simulate(self._eval_config, seeds, [(agent or self.agent()).rows(self._eval_config, len(seeds))])
        return np.array([-ep.J for ep in episodes]), np.array([ep.steps for ep in episodes], dtype=np.int64)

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
        seeds = list(range(e["seed"], e["seed"] + e["episodes"]))
        returns, lengths = self.evaluate(seeds)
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
            atomic_save(self.ckpt_dir / best["vecnormalize"], self.normalizer.save)
            self.best = best
            self._restore_best_folder()
        note = "new best" if new_best else f"best J={self.best['J_mean']:.6g} at {self.best['timesteps']}"
        _log(f"[eval] timesteps={t} J={-mean:.6g} ± {returns.std():.3g} ({len(returns)} episodes)  {note}"
             f"  wall={self._wall():.0f}s")
        if self.on_eval is not None and self.on_eval(t, seeds, -mean) and self._learning:
            self.stopped = True
            raise _StopTraining  # (ARS ignores a callback's False: stop every algorithm alike)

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
        atomic_save(ck / manifest["vecnormalize"], self.normalizer.save)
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
            written=now(),
        )
        write_json(ck / "manifest.json", manifest)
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
        if self.model.num_timesteps == 0 and self.cfg["eval"]["freq"] > 0 and self.algo in RESIDUAL:
            self.do_eval(0)  # the untrained residual (zero: the base controller) is a candidate too
        self._learning = True
        try:
            self._learn(remaining, log_interval)
        except _StopTraining:
            pass
        finally:
            self._learning = False

    def _callbacks(self) -> Any:
        from stable_baselines3.common.callbacks import CallbackList

        boundary = BoundaryCallback(self.on_boundary)
        if self.common_episodes is None:
            return boundary
        return CallbackList([boundary, CommonEpisodesCallback(self.common_episodes, self.cfg["seed"])])

    def _learn(self, remaining: int, log_interval: int) -> None:
        self.model.learn(
            total_timesteps=remaining,
            callback=self._callbacks(),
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
        self._write_agent_config(self.run_dir, None)  # a stale fingerprint goes before the files change
        atomic_save(self.run_dir / "model.zip", self.model.save)
        atomic_save(self.run_dir / "vecnormalize.pkl", self.normalizer.save)
        self._write_agent_config(self.run_dir, self.normalizer)
        wall = self._wall()
        overhead = self.overhead_before + self.overhead
        steps_this = t - int(self.segments[-1]["start"])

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
                           **_stats(final_eval)},
            "best_eval": self.best,
            "segments": [dict(s, end=s.get("end", t)) for s in self.segments],
        }
        seeds = self.cfg["test"]["seeds"]
        if seeds:
            test = {"seeds": seeds, "final": _stats(self.evaluate(seeds)[0])}
            if self.best is not None:
                best_agent = TrainedAgent(
                    algorithm_class(self.algo).load(self.ckpt_dir / self.best["model"], device=self.device),
                    load_normalizer(self.ckpt_dir / self.best["vecnormalize"]), self.cfg,
                    name=f"{self.run_dir.name}-best")
                test["best"] = {"timesteps": self.best["timesteps"], **_stats(self.evaluate(seeds, best_agent)[0])}
            metrics["test"] = test
        write_json(self.run_dir / "metrics.json", metrics, indent=2)
        msg = f"done: {t} timesteps in {wall:.0f} s ({metrics['steps_per_s']:.0f} steps/s training)"
        msg += f"; final J={metrics['final_eval']['J_mean']:.6g} (validation)"
        if seeds:
            msg += f", test J={metrics['test']['final']['J_mean']:.6g}"
            if "best" in metrics["test"]:
                msg += f", best model test J={metrics['test']['best']['J_mean']:.6g}"
        _log(msg)
        return metrics


def configure_torch(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(threads)
    except RuntimeError:  # already set (or parallel work started) in this process
        pass
    torch.use_deterministic_algorithms(True, warn_only=True)


def _run(trainer: Trainer, manifest: dict[str, Any] | None, resume: bool) -> dict[str, Any]:
    if resume:
        trainer._remove_stale(manifest)
    if manifest is not None:
        trainer.build_resumed(manifest)
    else:
        trainer.build_fresh()
    trainer.learn()
    return trainer.finalize()


def start_run(cfg: dict[str, Any], run_dir: str | Path, *, device: str = "cpu", threads: int = 1,
              tensorboard: str | None = None, progress: bool = False, verbose: int = 1,
              command: str | None = None, on_eval: EvalHook | None = None) -> dict[str, Any]:
    """Train the run configured by ``cfg`` (:func:`train.rl.run_config.resolve_config`) in the new
    or empty folder ``run_dir``; returns the metrics. ``command``: the command as typed, recorded in
    ``config.yml`` (default: this process's arguments).

    ``on_eval(t, seeds, J)``, if given, is called after every validation (timestep, the seeds
    evaluated, the mean cost); when it returns True training stops there and the run
    is left unfinished (no final evaluation, no ``metrics.json``): the result is then
    ``{"stopped": True, "timesteps", "best_eval", "evaluations"}`` (a pruned tuning trial).

    Raises:
        train.io.RunLocked: another training holds ``run_dir``.
        UsageError: ``run_dir`` already holds a run or other files; hyperparameters the
            algorithm rejects.
    """
    configure_torch(threads)
    run_dir = Path(run_dir)
    with RunLock(run_dir):
        if (run_dir / "config.yml").exists():
            raise UsageError(f"--output: {run_dir} already holds a run; continue it with --resume or choose "
                             "another folder")
        if any(p.name != RunLock.NAME for p in run_dir.iterdir()):
            raise UsageError(f"--output: {run_dir} exists and is not an empty folder")
        cfg = dict(cfg)
        cfg["name"] = run_dir.name
        cfg["command"] = command if command is not None else command_line()
        cfg["created"] = now()
        cfg["versions"] = versions()
        trainer = Trainer(cfg, run_dir, device=device, tensorboard=tensorboard, progress=progress, verbose=verbose,
                          on_eval=on_eval)
        trainer.build_fresh()  # hyperparameters the algorithm rejects: refused before config.yml exists
        atomic_write_text(run_dir / "config.yml", dump_config(cfg))
        trainer.learn()
        if trainer.stopped:
            return {"stopped": True, "timesteps": int(trainer.model.num_timesteps), "best_eval": trainer.best,
                    "evaluations": trainer.evaluations}
        return trainer.finalize()


def resume_run(run_dir: str | Path, *, timesteps: int | None = None, algo: str | None = None, device: str = "cpu",
               threads: int = 1, tensorboard: str | None = None, progress: bool = False, verbose: int = 1,
               command: str | None = None) -> dict[str, Any] | None:
    """Continue the run in ``run_dir`` from its latest checkpoint, to ``timesteps`` in all (default:
    its configured ``n_timesteps``). A finished run is left untouched (returns None). The resume is
    recorded in ``config.yml`` (``resumes``) only when training continues.

    Raises:
        train.io.RunLocked: another training holds ``run_dir``.
        UsageError: not a run folder; a damaged ``config.yml``, manifest, checkpoint or
            ``metrics.json``; ``algo`` other than the run's; ``timesteps`` below what it has done.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"--resume: {run_dir} is not a run folder (it does not exist)")
    configure_torch(threads)
    with RunLock(run_dir):
        cfg = read_run_config(run_dir)
        if algo is not None and algo != cfg["algo"]:
            raise UsageError(f"--algo {algo}: the run in {run_dir} is {cfg['algo']}")
        manifest = read_manifest(run_dir)
        done = read_metrics(run_dir)
        reached = int(manifest["timesteps"]) if manifest else 0
        finished = int(done.get("timesteps", 0)) if done else 0
        target = cfg["n_timesteps"] if timesteps is None else int(timesteps)
        if target < max(reached, finished):
            raise UsageError(f"--timesteps {target} is below the {max(reached, finished)} timesteps the run in "
                             f"{run_dir} has done")
        if done is not None and finished >= target:
            _log(f"{run_dir}: already complete ({finished} timesteps)")
            return None
        cfg["n_timesteps"] = target
        cfg.setdefault("resumes", []).append(
            {"command": command if command is not None else command_line(), "at": now(), "n_timesteps": target})
        atomic_write_text(run_dir / "config.yml", dump_config(cfg))
        trainer = Trainer(cfg, run_dir, device=device, tensorboard=tensorboard, progress=progress, verbose=verbose)
        if manifest is None:
            _log(f"{run_dir}: no checkpoint yet, starting from 0 timesteps")
            shutil.rmtree(run_dir / "best", ignore_errors=True)
        return _run(trainer, manifest, resume=True)
