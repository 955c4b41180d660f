"""``ema-degradation train`` (train/rl/trainer.py) and trained-agent loading (train/rl/agents.py).

Each training runs through the CLI, on tiny networks and 50-step episodes: in this process
(fixture ``run_cli``: ``sys.argv`` set, ``train.cli.main()`` called), and in a process of its own
only where the process matters (a run killed with SIGKILL, a folder locked by another process,
the same seed in two processes). The checks are against independent facts: the installed package
versions, a single ``gym.make`` env stepped here with its ``info["utility"]`` summed in float64,
the SB3 replay buffer's own fill counter, the exit status.
"""

from __future__ import annotations

import importlib.metadata
import inspect
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from fast_training import fast_hyperparams_file
from rollout import episode_cost

import ema_env  # noqa: F401  (registers the id)

ENV_ID = "EMADegradation-v0"
HYPERPARAMS = Path(__file__).resolve().parents[1] / "train" / "hyperparams"

#: Fast settings: 50-step episodes, 2 evaluation / 2 test episodes, tiny networks.
FAST_ENV = ["episode_steps:50"]
FAST_HP = {
    "ppo": ["n_steps:32", "batch_size:32", "n_epochs:2", "policy_kwargs:dict(net_arch=[16, 16])"],
    "sac": ["learning_starts:64", "batch_size:32", "train_freq:8", "gradient_steps:8",
            "buffer_size:5000", "policy_kwargs:dict(net_arch=[16, 16])"],
    "td3": ["learning_starts:64", "batch_size:32", "train_freq:8", "gradient_steps:8",
            "buffer_size:5000", "policy_kwargs:dict(net_arch=[16, 16])"],
}
FAST_N_ENVS = {"ppo": 2, "sac": 1, "td3": 2}


def _train_cmd(algo: str, out: Path, n: int, *extra: str, env: list[str] | None = None,
               eval_freq: int = 160, ckpt_freq: int = 160) -> list[str]:
    """The arguments of ``ema-degradation train`` (after the program name) of a fast run."""
    out.parent.mkdir(parents=True, exist_ok=True)
    return [
        "train", "--algo", algo, "-n", str(n), "-o", str(out),
        "--hyperparams-file", str(fast_hyperparams_file(algo, out.parent)),
        "--n-envs", str(FAST_N_ENVS[algo]), "--env-kwargs", *FAST_ENV, *(env or []),
        "--hyperparams", *FAST_HP[algo], "--eval-freq", str(eval_freq), "--eval-episodes", "2",
        "--test-episodes", "2", "--checkpoint-freq", str(ckpt_freq), "--verbose", "0", *extra,
    ]


def _process(args: list[str]) -> list[str]:
    """The command line of ``args`` run in a process of its own."""
    return [sys.executable, "-m", "train", *args]


def _run(run_cli, args: list[str]) -> str:
    """``ema-degradation *args`` in this process; its stdout (exit status 0 asserted)."""
    code, out, err = run_cli(*args)
    assert code == 0, f"{args}\nstdout:\n{out}\nstderr:\n{err}"
    return out


def _episode_cost(agent, env_kwargs: dict, seed: int) -> tuple[float, int]:
    """J = Σ U_k of one episode on a single gym env, summed here in float64."""
    env = gym.make(ENV_ID, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        assert reward == -info["utility"]
        total += info["utility"]
        steps += 1
        done = terminated or truncated
    return total, steps


# ---------------------------------------------------------------------- smoke: train, save, load, evaluate
SMOKE = {
    # algo: extra env kwargs (the agents differ in observation size / action scale on purpose)
    "ppo": [],
    "sac": ["preview_steps:2"],
    "td3": ["action_limit:10.0"],
}


@pytest.mark.parametrize("algo", sorted(SMOKE))
def test_train_save_load_evaluate(algo, tmp_path, run_cli):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from train.rl.agents import find_agents, load_agent

    out = tmp_path / f"{algo}_run"
    n = 320  # a multiple of the rollout (PPO: 32 steps × 2 envs; SAC/TD3: train_freq 8 × n_envs)
    _run(run_cli, _train_cmd(algo, out, n, "--seed", "5", env=SMOKE[algo]))

    for name in ("config.yml", "model.zip", "vecnormalize.pkl", "evaluations.npz", "metrics.json",
                 "checkpoints/manifest.json", "best/model.zip", "best/vecnormalize.pkl", "best/config.yml"):
        assert (out / name).is_file(), name
    cfg = yaml.safe_load((out / "config.yml").read_text())
    expected_env = {"episode_steps": 50}
    for item in SMOKE[algo]:
        key, value = item.split(":")
        expected_env[key] = yaml.safe_load(value)
    assert cfg["algo"] == algo and cfg["env_id"] == ENV_ID and cfg["seed"] == 5
    assert cfg["env_kwargs"] == expected_env
    assert cfg["hyperparams"]["policy_kwargs"] == "dict(net_arch=[16, 16])"
    assert "--algo" in cfg["command"] and algo in cfg["command"]
    assert cfg["versions"]["stable-baselines3"] == importlib.metadata.version("stable-baselines3")
    assert cfg["versions"]["torch"] == importlib.metadata.version("torch")

    agent = load_agent(out)
    assert agent.algo == algo and agent.env_kwargs == expected_env and agent.path == out
    assert agent.model.num_timesteps == n
    assert agent.observation_space.shape == (7 + expected_env.get("preview_steps", 0),)
    # the policy network has the requested size
    linear = [m for m in agent.model.policy.modules() if m.__class__.__name__ == "Linear"]
    assert {m.out_features for m in linear} >= {16}

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["timesteps"] == n == metrics["n_timesteps"]
    assert metrics["wall_time_s"] > 0 and metrics["steps_per_s"] > 0

    # evaluations.npz as SB3's EvalCallback writes it, ending at the last timestep
    ev = np.load(out / "evaluations.npz")
    assert ev["timesteps"][-1] == n and np.all(np.diff(ev["timesteps"]) > 0)
    assert ev["results"].shape == (len(ev["timesteps"]), 2)
    assert np.all(ev["ep_lengths"] == 50)

    # the reloaded agent on a single gym env, costs summed here, reproduces the run's numbers
    test = metrics["test"]
    for seed, J in zip(test["seeds"], test["final"]["J"]):
        cost, steps = _episode_cost(agent, expected_env, seed)
        assert steps == 50
        assert cost == pytest.approx(J, rel=1e-5)
    assert metrics["test"]["final"]["J_mean"] == pytest.approx(-metrics["test"]["final"]["mean_return"])
    val = metrics["final_eval"]
    cost, _ = _episode_cost(agent, expected_env, val["seeds"][0])
    assert cost == pytest.approx(val["J"][0], rel=1e-5)
    assert val["J_mean"] == pytest.approx(-ev["results"][-1].mean(), rel=1e-12)

    # SB3's evaluate_policy runs it like any model, on raw observations
    env = Monitor(gym.make(ENV_ID, **expected_env))
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, return_episode_rewards=True)
    assert lengths == [50, 50] and np.all(np.isfinite(rewards)) and max(rewards) < 0

    best = load_agent(out / "best")
    assert best.algo == algo
    assert metrics["best_eval"]["J_mean"] == pytest.approx(min(-ev["results"].mean(axis=1)))
    assert sorted(find_agents(tmp_path)) == [out]


def test_mismatched_env_is_refused_clearly(tmp_path, run_cli):
    from ema_env.sb3 import make_sb3_vec_env
    from train.rl.agents import AgentLoadError, find_agents, load_agent

    run = tmp_path / "sac_preview"  # observation (9,)
    _run(run_cli, _train_cmd("sac", run, 128, "--test-episodes", "0", env=["preview_steps:2"], eval_freq=0,
                             ckpt_freq=0))
    agent = load_agent(run)
    # a different preview: other observation shape, named with both shapes and the kwarg
    with pytest.raises(ValueError, match=r"preview_steps") as err:
        load_agent(run, env_kwargs={"preview_steps": 5})
    msg = str(err.value)
    assert "(9,)" in msg and "(12,)" in msg and "trained with 2" in msg
    # the default env (preview 0) through check_env on an env object
    with pytest.raises(ValueError, match=r"\(9,\).*\(7,\)"):
        agent.check_env(gym.make(ENV_ID))
    # same shape, other action scale: the observation bounds differ and action_limit is named
    with pytest.raises(ValueError, match=r"action_limit: trained with 50.0, env has 10.0"):
        agent.check_env(make_sb3_vec_env(2, seed=0, preview_steps=2, action_limit=10.0))
    # what does not change the spaces is fine: another task, episode length, reference
    agent.check_env(gym.make(ENV_ID, preview_steps=2, episode_steps=3000, Q1=1e9, reference="sine"))
    load_agent(run, env_kwargs={"preview_steps": 2, "episode_steps": 10})
    # wrong observations to predict: a clear error, not a torch shape error
    with pytest.raises(ValueError, match=r"\(9,\) or \(n, 9\)"):
        agent.predict(np.zeros(7, dtype=np.float32))
    action, _ = agent.predict(np.zeros((3, 9), dtype=np.float32))
    assert action.shape == (3, 1) and np.all(np.abs(action) <= 1)

    # find_agents lists complete agent folders only; load_agent names what is missing
    assert find_agents(tmp_path / "nowhere") == []
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "model.zip").write_bytes(b"")
    assert find_agents(tmp_path) == [run]
    with pytest.raises(AgentLoadError, match="vecnormalize.pkl"):
        load_agent(tmp_path / "half")
    with pytest.raises(AgentLoadError, match="does not exist"):
        load_agent(tmp_path / "nowhere")


# ---------------------------------------------------------------------- resume after kill -9
def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 90) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"training ended (code {proc.returncode}) before {path} appeared:\n{out}\n{err}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail(f"{path} did not appear within {timeout} s")
        time.sleep(0.02)


@pytest.mark.parametrize("algo, ckpt", [("sac", 160), ("ppo", 128)])
def test_resume_after_kill(algo, ckpt, tmp_path, run_cli):
    """Kill -9 a run (a process of its own) after its first checkpoint, resume it (here),
    extended to a total ``n`` with -n."""
    from stable_baselines3.common.save_util import load_from_pkl

    from train.rl.agents import load_agent

    out = tmp_path / f"{algo}_killed"
    proc = subprocess.Popen(_process(_train_cmd(algo, out, 100 * ckpt, eval_freq=ckpt, ckpt_freq=ckpt)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    manifest_path = out / "checkpoints" / "manifest.json"
    _wait_for(manifest_path, proc)
    time.sleep(0.3)  # kill somewhere after the first checkpoint, maybe in the middle of a write
    proc.kill()
    proc.communicate()
    assert proc.returncode == -9
    assert not (out / "metrics.json").exists()
    manifest = json.loads(manifest_path.read_text())
    t_kill = manifest["timesteps"]
    assert 0 < t_kill and t_kill % ckpt == 0
    ev_before = np.load(out / "evaluations.npz")
    # the debris of a write interrupted by the kill: a temporary file and an unlisted checkpoint
    (out / "checkpoints" / ".model_99999_steps.abc.tmp.zip").write_bytes(b"garbage")
    (out / "checkpoints" / f"model_{t_kill + 10 * ckpt}_steps.zip").write_bytes(b"garbage")

    n = t_kill + 2 * ckpt
    stdout = _run(run_cli, ["train", "--resume", "-o", str(out), "-n", str(n), "--verbose", "0"])
    assert f"resumed {out} from checkpoint at {t_kill} timesteps" in stdout
    assert not (out / "checkpoints" / ".model_99999_steps.abc.tmp.zip").exists()
    assert not (out / "checkpoints" / f"model_{t_kill + 10 * ckpt}_steps.zip").exists()

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["timesteps"] == n == metrics["n_timesteps"]
    assert load_agent(out).model.num_timesteps == n
    assert yaml.safe_load((out / "config.yml").read_text())["n_timesteps"] == n
    seg = metrics["segments"]
    assert [s["resumed_from"] for s in seg] == [None, t_kill]
    assert seg[1]["start"] == t_kill and seg[1]["end"] == n
    ev = np.load(out / "evaluations.npz")
    kept = ev_before["timesteps"] <= t_kill
    assert np.array_equal(ev["timesteps"][: kept.sum()], ev_before["timesteps"][kept])
    assert np.array_equal(ev["results"][: kept.sum()], ev_before["results"][kept])
    assert list(ev["timesteps"][kept.sum():]) == [t_kill + ckpt, n]
    if algo in ("sac", "td3"):
        # the final buffer holds every transition, including those from before the kill
        rb = load_from_pkl(out / "checkpoints" / f"replay_buffer_{n}_steps.pkl")
        assert not rb.full and rb.pos * rb.n_envs == n
        assert seg[1]["replay_buffer_transitions"] == t_kill
    # resuming a finished run does nothing
    assert "already complete" in _run(run_cli, ["train", "--resume", "-o", str(out)])


# ---------------------------------------------------------------------- determinism
def test_same_seed_same_run(tmp_path, run_cli):
    """Seed 11 in a process of its own and seed 11 here (after whatever this process ran before):
    the same run; seed 12: another."""
    runs = {"a": 11, "b": 11, "c": 12}
    a = subprocess.Popen(_process(_train_cmd("sac", tmp_path / "a", 256, "--seed", "11")),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for k in ("b", "c"):
        _run(run_cli, _train_cmd("sac", tmp_path / k, 256, "--seed", str(runs[k])))
    out, err = a.communicate(timeout=300)
    assert a.returncode == 0, f"a:\n{out}\n{err}"
    ev = {k: np.load(tmp_path / k / "evaluations.npz") for k in runs}
    me = {k: json.loads((tmp_path / k / "metrics.json").read_text()) for k in runs}
    assert np.array_equal(ev["a"]["timesteps"], ev["b"]["timesteps"])
    assert np.array_equal(ev["a"]["results"], ev["b"]["results"])
    assert me["a"]["test"]["final"]["J"] == me["b"]["test"]["final"]["J"]
    assert not np.array_equal(ev["a"]["results"], ev["c"]["results"])
    assert me["a"]["test"]["final"]["J"] != me["c"]["test"]["final"]["J"]


# ---------------------------------------------------------------------- CLI errors
def _cli_error(argv: list[str], capsys) -> str:
    from train.cli import main

    assert main(argv) == 2, argv
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err  # one line, no traceback
    return err


BAD_FLAGS = [
    (["--algo", "a2c"], ["--algo", "a2c"]),
    (["--algo", "sac", "-n", "0"], ["--timesteps", "0"]),
    (["--algo", "sac", "-n", "1.5"], ["--timesteps"]),
    (["--algo", "sac", "--seed", "-3"], ["--seed"]),
    (["--algo", "sac", "--n-envs", "0"], ["--n-envs"]),
    (["--algo", "sac", "--eval-episodes", "0"], ["--eval-episodes"]),
    (["--algo", "sac", "--env-kwargs", "preview_steps:-1"], ["--env-kwargs", "preview_steps"]),
    (["--algo", "sac", "--env-kwargs", "bogus_kwarg:1"], ["--env-kwargs", "bogus_kwarg"]),
    (["--algo", "sac", "--env-kwargs", "preview_steps"], ["--env-kwargs", "key:value"]),
    (["--algo", "sac", "--eval-env-kwargs", "episode_steps:0"], ["--eval-env-kwargs", "episode_steps"]),
    (["--algo", "sac", "--hyperparams", "not_a_param:1"], ["--hyperparams", "not_a_param"]),
    (["--algo", "ppo", "--hyperparams", "noise_std:0.1"], ["--hyperparams", "noise_std"]),
    (["--algo", "sac", "--hyperparams", "learning_rate:lin_x"], ["learning_rate"]),
    (["--algo", "sac", "--hyperparams", "policy_kwargs:dict(net_arch=[64,"], ["policy_kwargs"]),
    (["--algo", "sac", "--hyperparams", "normalize:dict(norm_obz=True)"], ["normalize", "norm_obz"]),
    (["--algo", "sac", "--hyperparams", "reward_scale:-1"], ["reward_scale"]),
    (["--algo", "sac", "--hyperparams", "gamma:5"], ["gamma", "(0, 1]"]),
    (["--algo", "ppo", "--hyperparams", "batch_size:-3"], ["batch_size"]),
    (["--algo", "sac", "--hyperparams", "policy_kwargs:dict(net_arch=[-1])"], ["net_arch"]),
    (["--algo", "sac", "--hyperparams", "env_kwargs:[1]"], ["env_kwargs", "mapping"]),
    (["--algo", "sac", "--hyperparams", "tau:0"], ["tau"]),
    (["--algo", "sac", "--env-kwargs", "Q1:"], ["--env-kwargs", "no value"]),
    ([], ["--algo"]),
    (["--resume"], ["--resume", "--output"]),
]


@pytest.mark.parametrize("argv, words", BAD_FLAGS, ids=[" ".join(a) or "no-algo" for a, _ in BAD_FLAGS])
def test_bad_flags_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _cli_error(["train", *argv, "-o", str(tmp_path / "run")] if "--resume" not in argv
                     else ["train", *argv], capsys)
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "run").exists() and not (tmp_path / "runs").exists()


def test_resume_errors_exit_2(capsys, tmp_path):
    from train.rl.run_config import dump_config, resolve_config

    run = tmp_path / "sac_run"  # a run folder as far as the checks before training go
    run.mkdir()
    (run / "config.yml").write_text(dump_config(resolve_config("sac", timesteps=100)))
    err = _cli_error(["train", "--resume", "-o", str(tmp_path / "nope")], capsys)
    assert "--resume" in err and "not a run folder" in err
    (tmp_path / "empty").mkdir()
    err = _cli_error(["train", "--resume", "-o", str(tmp_path / "empty")], capsys)
    assert "--resume" in err and "config.yml" in err
    err = _cli_error(["train", "--resume", "-o", str(run), "--seed", "3"], capsys)
    assert "--seed" in err and "cannot be changed" in err
    err = _cli_error(["train", "--resume", "-o", str(run), "--algo", "ppo"], capsys)
    assert "--algo" in err and "sac" in err
    err = _cli_error(["train", "--algo", "sac", "-o", str(run)], capsys)
    assert "--output" in err and "--resume" in err


def test_tensorboard_flag_needs_tensorboard(capsys, tmp_path):
    import importlib.util

    if importlib.util.find_spec("tensorboard") is not None:
        pytest.skip("tensorboard is installed")
    err = _cli_error(["train", "--algo", "sac", "--tensorboard", str(tmp_path / "tb"), "-o", str(tmp_path / "r")],
                     capsys)
    assert "--tensorboard" in err and "tensorboard" in err


# ---------------------------------------------------------------------- config parsing
def test_key_value_parsing():
    from train.cli.options import parse_key_values
    from train.errors import UsageError as CLIError

    got = parse_key_values(["a:1", "b=2.5", "c:[1, 2]", "d:{'x': 1}", "e:random_steps", "f:1e8",
                            "g=dict(x=1)", "h:'quoted'", "i:True"], "--x")
    assert got == {"a": 1, "b": 2.5, "c": [1, 2], "d": {"x": 1}, "e": "random_steps", "f": 1e8,
                   "g": "dict(x=1)", "h": "quoted", "i": True}
    with pytest.raises(CLIError, match="--x"):
        parse_key_values(["1a:3"], "--x")
    with pytest.raises(CLIError, match="--x"):
        parse_key_values(["a:"], "--x")


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_hyperparams_files(algo):
    """The shipped YAML files are zoo-format entries whose keys the algorithm or the zoo accepts (the
    project's own keys stand in the ``ema-degradation`` entry, which the zoo does not read)."""
    import stable_baselines3 as sb3

    data = yaml.safe_load((HYPERPARAMS / f"{algo}.yml").read_text())
    hp = data[ENV_ID]
    cls = getattr(sb3, algo.upper())
    ctor = set(inspect.signature(cls.__init__).parameters)
    zoo = {"n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "vec_env_wrapper"}
    if algo != "ppo":
        zoo |= {"noise_type", "noise_std"}
    assert set(hp) <= ctor | zoo, set(hp) - ctor - zoo
    assert float(hp["n_timesteps"]) >= 1 and int(hp.get("n_envs", 1)) >= 1
    gym.make(ENV_ID, **(hp.get("env_kwargs") or {}))  # valid env kwargs


# ---------------------------------------------------------------------- one run folder, one training
def test_second_training_of_a_folder_is_refused_and_the_lock_dies_with_its_holder(tmp_path, run_cli):
    """A training in a process of its own holds the folder: a second one and a resume (here) are
    refused at once; killed with SIGKILL, its lock goes with it and the run resumes."""
    run = tmp_path / "shared"
    first = subprocess.Popen(_process(_train_cmd("sac", run, 100_000, "--seed", "1", eval_freq=0, ckpt_freq=256)),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(run / "checkpoints" / "manifest.json", first)
    t0 = time.monotonic()
    code, _, err = run_cli(*_train_cmd("sac", run, 600, "--seed", "2"))
    assert code == 2, err
    assert str(run) in err and "in use by another training" in err
    assert len(err.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 60  # refused at once, not after training
    assert yaml.safe_load((run / "config.yml").read_text())["seed"] == 1
    # a resume while the first one runs is refused too
    code, _, err = run_cli("train", "--resume", "-o", str(run))
    assert code == 2 and "in use" in err
    assert first.poll() is None  # the refusals were made while the holder was alive
    first.kill()
    first.communicate()
    # kill -9 released the lock with the process: the run resumes
    t_kill = json.loads((run / "checkpoints" / "manifest.json").read_text())["timesteps"]
    stdout = _run(run_cli, ["train", "--resume", "-o", str(run), "-n", str(t_kill + 256), "--verbose", "0"])
    assert f"resumed {run} from checkpoint at {t_kill} timesteps" in stdout


def test_resume_bookkeeping_and_damaged_run_files(tmp_path, capsys, run_cli):
    run = tmp_path / "done"
    _run(run_cli, _train_cmd("sac", run, 128, "--test-episodes", "0", eval_freq=0, ckpt_freq=64))
    config = (run / "config.yml").read_bytes()
    # a finished run: --resume without -n, or with what it has done, changes nothing
    for extra in ([], ["-n", "128"]):
        assert "already complete" in _run(run_cli, ["train", "--resume", "-o", str(run), *extra])
        assert (run / "config.yml").read_bytes() == config
    # fewer timesteps than done: refused, nothing rewritten
    err = _cli_error(["train", "--resume", "-o", str(run), "-n", "100"], capsys)
    assert "--timesteps 100" in err and "128" in err
    assert (run / "config.yml").read_bytes() == config
    # damaged files: one line naming the file
    backup = tmp_path / "backup"
    shutil.copytree(run, backup)
    for name, data in (("metrics.json", b"{not json"), ("checkpoints/manifest.json", b"\x00\x01garbage"),
                       ("config.yml", b"algo: [sac\n"), ("checkpoints/model_128_steps.zip", b"PK\x03\x04 truncated")):
        shutil.rmtree(run)
        shutil.copytree(backup, run)
        if name == "checkpoints/model_128_steps.zip":
            (run / "metrics.json").unlink()  # unfinished, so that it resumes from the checkpoint
        (run / name).write_bytes(data)
        err = _cli_error(["train", "--resume", "-o", str(run), "-n", "256"], capsys)
        assert Path(name).name.split("_")[0] in err or "checkpoint" in err, (name, err)


@pytest.mark.parametrize("content, words", [
    (b"\x89PNG\r\n\x1a\n\x00\x00binary", ["not a text"]),
    (b"EMADegradation-v0:\n  env_kwargs: [1, 2]\n", ["env_kwargs must be a mapping"]),
    (b"EMADegradation-v0:\n  env_kwargs: preview_steps\n", ["env_kwargs must be a mapping"]),
    (b"EMADegradation-v0:\n  n_timesteps: 1000\n  policy_kwargs: 'dict(net_arch=[-1])'\n",
     ["net_arch", "positive layer widths"]),
    (b"EMADegradation-v0:\n  gamma: 5\n", ["gamma", "(0, 1]"]),
    (b"EMADegradation-v0:\n  batch_size: -3\n", ["batch_size", "[1, "]),
    (b"EMADegradation-v0: [1, 2]\n", ["must be a mapping"]),
])
def test_bad_hyperparameter_files(content, words, tmp_path, capsys):
    path = tmp_path / "hp.yml"
    path.write_bytes(content)
    err = _cli_error(["train", "--algo", "sac", "--hyperparams-file", str(path), "-o", str(tmp_path / "run")], capsys)
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "run").exists()


def test_frame_stacked_agent_on_noisy_outputs(tmp_path, run_cli):
    """``frame_stack`` (SB3's VecFrameStack of the raw observations, then normalised) on an env that
    shows y: the run's test costs equal the loaded agent stepped here on a single env, its
    ``predict`` keeping the stack (zeros before the first frame, reset at episode starts)."""
    from train.rl.agents import load_agent

    out = tmp_path / "stacked"
    env_kw = ["observation:output", "process_noise:0.01"]
    _run(run_cli, _train_cmd("sac", out, 192, "--seed", "3", "--test-episodes", "2", env=env_kw, eval_freq=0,
                             ckpt_freq=0) + ["--hyperparams", "frame_stack:3"])
    agent = load_agent(out)
    assert agent.frame_stack == 3 and agent.observation_space.shape == (4,)
    assert agent.model.observation_space.shape == (12,)
    metrics = json.loads((out / "metrics.json").read_text())
    kw = {"episode_steps": 50, "observation": "output", "process_noise": 0.01}
    trained_on = gym.make(ENV_ID, **kw)  # one frame's space is the env's (SB3 repeats each bound)
    np.testing.assert_array_equal(agent.observation_space.high, trained_on.observation_space.high)
    agent.check_env(trained_on)
    for seed, J in zip(metrics["test"]["seeds"], metrics["test"]["final"]["J"]):
        assert episode_cost(gym.make(ENV_ID, **kw), agent, seed) == pytest.approx(J, rel=1e-5)
