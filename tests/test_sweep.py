"""``ema-degradation sweep`` and ``tune``: the grid as documented, a finished run skipped and a run
killed with SIGKILL resumed (on a local Ray with two CPUs), tuning that evaluates only validation
seeds, and a trial stopped by its pruner."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from train.errors import UsageError
from train.sweep import SweepSpec, expand, parse_grid, resolve, run_state

pytest.importorskip("ray")

REPO = Path(__file__).resolve().parents[1]
TINY = ["--env-kwargs", "episode_steps:40", "--eval-env-kwargs", "episode_steps:40",
        "--hyperparams", "n_steps:64", "batch_size:64", "--eval-episodes", "2", "--test-episodes", "2"]


def test_grid_parsing_and_expansion():
    g = parse_grid(["thermal_model:linear,abs", "q1_range:(1e2,1e10),(1e8,1e8)", "preview_steps:[0, 20]"])
    assert g == {"thermal_model": ["linear", "abs"], "q1_range": [(1e2, 1e10), (1e8, 1e8)], "preview_steps": [0, 20]}
    runs = expand(SweepSpec(algos=["sac", "ppo"], seeds=[0, 1], grid={"thermal_model": ["linear", "abs"]}))
    assert [r.name for r in runs[:4]] == ["sac_thermal_model=linear_s0", "sac_thermal_model=linear_s1",
                                          "sac_thermal_model=abs_s0", "sac_thermal_model=abs_s1"]
    assert len(runs) == 2 * 2 * 2 and len({r.name for r in runs}) == 8
    assert {(r.algo, r.seed, r.grid_point["thermal_model"]) for r in runs} == {
        (a, s, t) for a in ("sac", "ppo") for s in (0, 1) for t in ("linear", "abs")}
    assert "thermal_model:'abs'" in runs[2].train_args
    for bad, match in ((["q1_range"], "expected key"), (["x:1,1"], "repeated"), (["1x:2"], "valid name"),
                       (["a:1", "a:2"], "twice")):
        with pytest.raises(UsageError, match=match):
            parse_grid(bad)
    with pytest.raises(UsageError, match="both"):
        expand(SweepSpec(algos=["sac"], grid={"thermal_model": ["abs"]}, env_kwargs={"thermal_model": "abs"}))


def test_a_folder_of_another_run_is_refused(tmp_path):
    from train.rl.run_config import dump_config

    spec = SweepSpec(algos=["sac"], seeds=[3], timesteps=1000)
    run = expand(spec)[0]
    cfg = resolve(spec, run)
    folder = tmp_path / run.name
    assert run_state(folder, cfg) == "new"
    folder.mkdir()
    (folder / "config.yml").write_text(dump_config({**cfg, "seed": 4}))
    with pytest.raises(UsageError, match="seed differ"):
        run_state(folder, cfg)
    (folder / "config.yml").write_text(dump_config(cfg))
    assert run_state(folder, cfg) == "resume"
    (folder / "metrics.json").write_text(json.dumps({"timesteps": 1000}))
    assert run_state(folder, cfg) == "done"
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    with pytest.raises(UsageError, match="no config.yml"):
        run_state(tmp_path / "junk", cfg)
    with pytest.raises(UsageError, match="run sac_s3: .*gamma"):
        resolve(SweepSpec(algos=["sac"], seeds=[3], hyperparams={"gamma": 5}), run)


def _sweep(out: Path, seeds: list[str], **popen) -> list[str]:
    return [sys.executable, "-m", "train", "sweep", "--algo", "ppo", "--seeds", *seeds, "-n", "6144",
            "--eval-freq", "0", "--checkpoint-freq", "512", "--num-cpus", "2", "--no-report", "-o", str(out), *TINY]


def test_sweep_skips_finished_runs_and_resumes_a_killed_one(tmp_path):
    out = tmp_path / "sweep"
    first = subprocess.run(_sweep(out, ["0"]), capture_output=True, text=True, timeout=300, cwd=REPO)
    assert first.returncode == 0, first.stdout + first.stderr
    done = out / "runs" / "ppo_s0" / "metrics.json"
    stamp = done.stat().st_mtime_ns

    proc = subprocess.Popen(_sweep(out, ["0", "1"]), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=REPO)
    manifest, lock = out / "runs" / "ppo_s1" / "checkpoints" / "manifest.json", out / "runs" / "ppo_s1" / ".lock"
    deadline = time.time() + 240
    while not manifest.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert manifest.exists(), "the run made no checkpoint"
    pid = int(lock.read_text().split()[1])  # the training process ("pid N on host")
    os.kill(pid, signal.SIGKILL)
    text, _ = proc.communicate(timeout=240)
    assert proc.returncode == 1 and "ppo_s1" in text and "resume" in text, text
    assert not (out / "runs" / "ppo_s1" / "metrics.json").exists()

    again = subprocess.run(_sweep(out, ["0", "1"]), capture_output=True, text=True, timeout=300, cwd=REPO)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "1 finished, 1 to resume" in again.stdout
    assert done.stat().st_mtime_ns == stamp  # the finished run was not touched
    record = json.loads((out / "sweep.json").read_text())
    assert record["runs"]["ppo_s0"]["state"] == "done" and record["runs"]["ppo_s1"]["state"] == "resume"
    import yaml

    cfg = yaml.safe_load((out / "runs" / "ppo_s1" / "config.yml").read_text())
    metrics = json.loads((out / "runs" / "ppo_s1" / "metrics.json").read_text())
    assert len(cfg["resumes"]) == 1 and metrics["timesteps"] == 6144
    assert metrics["segments"][-1]["resumed_from"] > 0  # from its checkpoint, not from scratch
    log = (out / "logs" / "ppo_s1.log").read_text()
    assert log.count("$ python -m train train") == 2 and "--resume" in log


def test_tune_evaluates_only_validation_seeds(tmp_path, monkeypatch):
    """Every episode a tuning trial simulates (spied on the rollout engine the trainer calls) has a
    validation seed: none of the held-out test seeds, none of the evaluation suite's."""
    import train.rl.trainer as trainer
    from train.evaluation.scenarios import select_scenarios
    from train.rl.run_config import EVAL_SEED, TEST_SEED
    from train.tune import TuneSpec, study_summary, tune_worker

    seen: list[int] = []
    real = trainer.simulate

    def spy(config, seeds, *a, **k):
        seen.extend(int(s) for s in seeds)
        return real(config, seeds, *a, **k)

    monkeypatch.setattr(trainer, "simulate", spy)
    import optuna

    out = tmp_path / "tune"
    out.mkdir()
    from train.tune import _storage

    optuna.create_study(study_name="ppo", storage=_storage(out), direction="minimize")
    spec = TuneSpec(algo="ppo", trials=2, timesteps=1024, eval_freq=512, eval_episodes=3,
                    env_kwargs={"episode_steps": 40}, eval_env_kwargs={"episode_steps": 40},
                    hyperparams={"n_steps": 64, "batch_size": 64}, sampler="random", pruner="none")
    assert tune_worker(spec.as_dict(), str(out), 0) == 2
    suite = {s.seed for s in select_scenarios("default", None, None)} - {0}
    assert seen and set(seen) == set(range(EVAL_SEED, EVAL_SEED + 3))
    assert not set(seen) & (suite | set(range(TEST_SEED, TEST_SEED + 1000)))
    summary = study_summary(out, "ppo")
    assert summary["counts"]["COMPLETE"] == 2
    assert all(t["seeds"] == list(range(EVAL_SEED, EVAL_SEED + 3)) for t in summary["trials"])


def test_pruned_trial_stops_training_at_the_evaluation(tmp_path):
    """``start_run(on_eval=…)`` returning True stops training there, for SB3 and for ARS (which
    ignores a callback's False), leaving an unfinished run."""
    from train.rl.run_config import resolve_config
    from train.rl.trainer import start_run

    for algo, hp in (("ppo", {"n_steps": 64, "batch_size": 64}), ("ars", {"n_delta": 2, "n_top": 1, "n_envs": 4})):
        cfg = resolve_config(algo, hyperparams=hp, env_kwargs={"episode_steps": 40},
                             eval_env_kwargs={"episode_steps": 40}, timesteps=20000, eval_freq=500,
                             eval_episodes=2, test_episodes=0, checkpoint_freq=0)
        calls: list[int] = []

        def stop_at_second(t: int, seeds: list[int], J: float, calls: list[int] = calls) -> bool:
            calls.append(t)
            return len(calls) >= 2

        res = start_run(cfg, tmp_path / algo, verbose=0, on_eval=stop_at_second)
        assert res["stopped"] and len(calls) == 2 and res["timesteps"] < 20000, (algo, res["timesteps"], calls)
        assert not (tmp_path / algo / "metrics.json").exists()


def test_tune_on_local_ray_writes_best_and_resumes(tmp_path):
    """Two workers on a local Ray with two CPUs; a second call with more trials continues the study."""
    cmd = [sys.executable, "-m", "train", "tune", "--algo", "ppo", "--workers", "2", "--num-cpus", "2",
           "-n", "512", "--eval-freq", "256", "--sampler", "random", "-o", str(tmp_path / "t"),
           "--env-kwargs", "episode_steps:40", "--eval-env-kwargs", "episode_steps:40",
           "--hyperparams", "n_steps:64", "batch_size:64", "--eval-episodes", "2"]
    p = subprocess.run([*cmd, "--trials", "2"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 0, p.stdout + p.stderr
    p = subprocess.run([*cmd, "--trials", "3"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 0, p.stdout + p.stderr
    rec = json.loads((tmp_path / "t" / "tune.json").read_text())
    assert rec["counts"]["COMPLETE"] == 3 and len(rec["trials"]) == 3
    best = min((t for t in rec["trials"]), key=lambda t: t["value"])
    assert rec["best"]["number"] == best["number"]
    import yaml

    from ema_env import ENV_ID

    entry = yaml.safe_load((tmp_path / "t" / "best.yml").read_text())[ENV_ID]
    for k, v in best["hyperparams"].items():
        assert entry[k] == v
    other = subprocess.run([*cmd[:-2], "--eval-episodes", "3", "--trials", "3"], capture_output=True, text=True,
                           timeout=300, cwd=REPO)
    assert other.returncode == 2 and "eval_episodes differ" in other.stderr
