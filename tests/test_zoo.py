"""rl-baselines3-zoo both ways: the zoo trains from the shipped hyperparameter files unchanged, and
``evaluate``, ``compare`` and ``pareto`` take the log folder it writes.

The agents are trained by ``python -m rl_zoo3.train`` itself (a real process: the zoo's own
command line, its registry of the env through ``--gym-packages ema_env``, its files), with tiny
settings; ``evaluate``'s J of the zoo's SAC is checked against an independent rollout of the zoo's
files (``SAC.load``, ``VecNormalize.load`` and a plain gymnasium loop on the same episodes), to
1e-6 relative: ``evaluate`` runs the actor as numpy float32 (:mod:`train.rl.fast_actor`, equal to
SB3's torch forward pass to ~1e-7 in the action), and an untrained agent's J is large and sensitive.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import ema_env  # noqa: F401 - registers the env
from train.cli import main
from train.rl.hyperparams import HYPERPARAMS_DIR

pytest.importorskip("rl_zoo3")

ENV_ID = "EMADegradation-v0"
#: tiny runs: a few hundred steps, small buffers and batches (the files' own keys all reach the zoo)
TINY = {
    "sac": ["-n", "200", "--hyperparams", "learning_starts:64", "buffer_size:500", "batch_size:32"],
    "td3": ["-n", "200", "--hyperparams", "learning_starts:64", "buffer_size:500", "batch_size:32"],
    "ppo": ["-n", "128", "--hyperparams", "n_steps:64", "batch_size:64", "n_epochs:1", "n_envs:2"],
}
SCENARIOS = ["heldout_random_steps_00", "heldout_sine_00"]
HORIZON = 150


@pytest.fixture(scope="module")
def zoo_logs(tmp_path_factory) -> Path:
    """``logs/`` of the zoo after one tiny run of each of sac.yml, td3.yml and ppo.yml (run at once)."""
    root = tmp_path_factory.mktemp("zoo")
    procs = {}
    for algo, extra in TINY.items():
        cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", ENV_ID, "--gym-packages", "ema_env",
               "-conf", str(HYPERPARAMS_DIR / f"{algo}.yml"), *extra, "--eval-freq", "-1", "-f", "logs",
               "--seed", "1", "--num-threads", "1"]
        procs[algo] = subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = {algo: p.communicate(timeout=300)[0] for algo, p in procs.items()}
    for algo, p in procs.items():
        assert p.returncode == 0, f"rl_zoo3.train --algo {algo} failed:\n{out[algo][-3000:]}"
    return root / "logs"


@pytest.mark.parametrize("algo", sorted(TINY))
def test_the_zoo_trains_from_the_shipped_file(zoo_logs, algo):
    run = zoo_logs / algo / f"{ENV_ID}_1"
    assert (run / f"{ENV_ID}.zip").is_file()
    assert (run / ENV_ID / "vecnormalize.pkl").is_file()  # every shipped SB3 file normalises observations
    saved = (run / ENV_ID / "config.yml").read_text()
    if algo == "td3":  # the reward scaling reached the zoo as its vec_env_wrapper
        assert "train.rl.wrappers.ScaledReward" in saved and "scale: 0.01" in saved


def _zoo_rollout_costs(run: Path) -> list[float]:
    """``J = −Σ reward`` of each scenario's episode, from the zoo's files alone: SB3's ``SAC.load``,
    ``VecNormalize.load`` and one gymnasium env per episode."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from train.evaluation.scenarios import select_scenarios

    shipped = yaml.safe_load((HYPERPARAMS_DIR / "sac.yml").read_text())[ENV_ID]["env_kwargs"]
    interface = {k: shipped[k] for k in ("preview_steps", "action_limit")}  # what the agent was trained with
    model = SAC.load(run / f"{ENV_ID}.zip", device="cpu")
    costs = []
    for sc in select_scenarios("heldout", SCENARIOS, HORIZON):
        kwargs = {**sc.env_kwargs, **interface}
        norm = VecNormalize.load(str(run / ENV_ID / "vecnormalize.pkl"),
                                 DummyVecEnv([lambda kw=kwargs: gym.make(ENV_ID, **kw)]))
        env = gym.make(ENV_ID, **kwargs)
        obs, _ = env.reset(seed=sc.seed)
        J, done = 0.0, False
        while not done:
            action, _ = model.predict(norm.normalize_obs(obs[None]), deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action[0])
            J -= float(reward)
            done = terminated or truncated
        costs.append(J)
    return costs


def test_evaluate_takes_a_zoo_log_folder(zoo_logs, tmp_path, capsys):
    run = zoo_logs / "sac" / f"{ENV_ID}_1"
    out = tmp_path / "ev"
    code = main(["evaluate", "--agent", str(run), "--scenarios", *SCENARIOS, "--horizon", str(HORIZON),
                 "--no-optimum", "--no-progress", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    record = json.loads((out / "results.json").read_text())
    name = f"sac_{ENV_ID}_1"  # named by its folder (the zoo's folder names repeat across algorithms)
    assert name in record["policies"] and record["agent_runs"] == {name: None}
    rows = {r["scenario"]: r for r in record["rows"] if r["policy"] == name}
    expected = _zoo_rollout_costs(run)
    for scenario, J in zip(SCENARIOS, expected):
        assert rows[scenario]["J"] == pytest.approx(J, rel=1e-6), scenario


def test_compare_and_pareto_take_zoo_agents(zoo_logs, tmp_path, capsys):
    """``compare --agents logs`` finds the zoo's runs under ``logs/<algo>/``; ``pareto --agent`` draws one."""
    out = tmp_path / "c"
    code = main(["compare", "--agents", str(zoo_logs), "--scenarios", SCENARIOS[0], "--policy", "exact",
                 "--horizon", "50", "--no-plots", "--no-progress", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    record = json.loads((out / "results.json").read_text())
    assert record["policies"] == ["exact", *(f"{a}_{ENV_ID}_1" for a in sorted(TINY))]
    out = tmp_path / "p"
    code = main(["pareto", "--agent", str(zoo_logs / "td3" / f"{ENV_ID}_1"), "--policy", "exact", "--q1", "1e8",
                 "--episodes", "1", "--no-cache", "--no-progress", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    points = json.loads((out / "pareto.json").read_text())["points"]
    assert f"td3_{ENV_ID}_1" in {p["policy"] for p in points}


def _copy(run: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "logs" / "sac" / run.name
    shutil.copytree(run, copy)
    return copy


def test_a_zoo_folder_without_its_statistics_is_refused_naming_them(zoo_logs, tmp_path, capsys):
    run = _copy(zoo_logs / "sac" / f"{ENV_ID}_1", tmp_path)
    (run / ENV_ID / "vecnormalize.pkl").unlink()
    out = tmp_path / "ev"
    code = main(["evaluate", "--agent", str(run), "--scenarios", SCENARIOS[0], "--horizon", "20", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("ema-degradation evaluate: error: --agent")
    assert f"{ENV_ID}/vecnormalize.pkl" in err and str(run) in err
    assert not out.exists()
    (run / f"{ENV_ID}.zip").unlink()
    code = main(["evaluate", "--agent", str(run), "--scenarios", SCENARIOS[0], "--horizon", "20", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and f"{ENV_ID}.zip" in err and not out.exists()


def test_a_zoo_folder_whose_statistics_contradict_its_normalize_is_refused(zoo_logs, tmp_path, capsys):
    """The zoo's ``normalize`` (here edited to ``false``: the zoo would not have normalised) is
    checked against the ``vecnormalize.pkl`` beside it, as a project folder's ``config.yml``."""
    run = _copy(zoo_logs / "sac" / f"{ENV_ID}_1", tmp_path)
    config = run / ENV_ID / "config.yml"
    text = config.read_text()
    assert "- - normalize\n    - true\n" in text
    config.write_text(text.replace("- - normalize\n    - true\n", "- - normalize\n    - false\n"))
    code = main(["evaluate", "--agent", str(run), "--scenarios", SCENARIOS[0], "--horizon", "20",
                 "--out", str(tmp_path / "ev")])
    _, err = capsys.readouterr()
    assert code == 2 and "norm_obs" in err and "vecnormalize.pkl" in err, err


def test_the_zoo_files_python_tags_are_not_run(zoo_logs, tmp_path, capsys):
    """Only the zoo's ``OrderedDict`` tag is read; any other Python tag is refused, not constructed."""
    run = _copy(zoo_logs / "sac" / f"{ENV_ID}_1", tmp_path)
    marker = tmp_path / "ran"
    (run / ENV_ID / "args.yml").write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    code = main(["evaluate", "--agent", str(run), "--scenarios", SCENARIOS[0], "--horizon", "20",
                 "--out", str(tmp_path / "ev")])
    _, err = capsys.readouterr()
    assert code == 2 and "args.yml" in err and not marker.exists(), err


# ---------------------------------------------------------------------- the files, read by `train`
def test_train_reads_the_project_entry_and_the_zoo_wrapper():
    from train.rl.run_config import resolve_config

    td3 = resolve_config("td3")
    assert td3["hyperparams"]["reward_scale"] == 0.01 and td3["hyperparams"]["reward_clip"] == 100.0
    assert "vec_env_wrapper" not in td3["hyperparams"]
    ppo = resolve_config("ppo")
    assert ppo["eval_env_kwargs"]["episode_steps"] == 3000 and ppo["env_kwargs"]["episode_steps"] == 1000
    raw = yaml.safe_load((HYPERPARAMS_DIR / "ppo.yml").read_text())
    assert "eval_env_kwargs" not in raw[ENV_ID] and raw["ema-degradation"]["eval_env_kwargs"] == {"episode_steps": 3000}


@pytest.mark.parametrize("extra, words", [
    ({"ema-degradation": {"gamma": 0.9}}, ["gamma", "ema-degradation", "both"]),
    ({ENV_ID: {"vec_env_wrapper": ["gym.wrappers.ClipReward"]}}, ["vec_env_wrapper", "ClipReward",
                                                                  "train.rl.wrappers.ScaledReward"]),
    ({ENV_ID: {"vec_env_wrapper": [{"train.rl.wrappers.ScaledReward": {"scale": 0.1, "offset": 1}}]}},
     ["vec_env_wrapper", "offset"]),
    ({ENV_ID: {"vec_env_wrapper": [{"train.rl.wrappers.ScaledReward": {"scale": 0.1}}], "reward_scale": 0.2}},
     ["vec_env_wrapper", "reward_scale"]),
])
def test_train_refuses_a_file_it_cannot_read_as_the_zoo_would(tmp_path, capsys, extra, words):
    data = yaml.safe_load((HYPERPARAMS_DIR / "sac.yml").read_text())
    for section, keys in extra.items():
        data.setdefault(section, {}).update(keys)
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    code = main(["train", "--algo", "sac", "--hyperparams-file", str(path), "-n", "10", "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and err.startswith("ema-degradation train: error:"), err
    assert all(w in err for w in words), err
    assert not out.exists()


def test_scaled_reward_refuses_a_bad_scale():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.rl.wrappers import ScaledReward

    venv = DummyVecEnv([lambda: gym.make(ENV_ID, episode_steps=5)])
    with pytest.raises(ValueError, match="scale"):
        ScaledReward(venv, scale=-1.0)
    with pytest.raises(ValueError, match="clip"):
        ScaledReward(venv, clip=float("nan"))
    wrapped = ScaledReward(venv, scale=0.5, clip=1.0)
    wrapped.reset()
    raw = DummyVecEnv([lambda: gym.make(ENV_ID, episode_steps=5)])
    wrapped.seed(3), raw.seed(3)
    wrapped.reset(), raw.reset()
    _, r_scaled, _, _ = wrapped.step(np.zeros((1, 1)))
    _, r_raw, _, _ = raw.step(np.zeros((1, 1)))
    assert r_scaled[0] == pytest.approx(np.clip(0.5 * r_raw[0], -1.0, 1.0), rel=1e-12)


# ---------------------------------------------------------------------- shipped agents, named by folder
def test_shipped_agents_are_named_by_their_folder(tmp_path, capsys):
    """``compare`` names each shipped agent by the folder a user loads (``ars``, not the run name
    its config records); the run name is kept in ``agent_runs``."""
    pretrained = HYPERPARAMS_DIR.parent / "pretrained"
    out = tmp_path / "c"
    code = main(["compare", "--scenarios", SCENARIOS[0], "--policy", "exact", "--horizon", "30", "--no-plots",
                 "--no-progress", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    record = json.loads((out / "results.json").read_text())
    folders = [Path(a).name for a in record["agents"]]
    assert {"ars", "sac", "residual_lspi", "lspi_q1"} <= set(folders)
    assert record["policies"] == ["exact", *folders]
    for folder in folders:
        run = yaml.safe_load((pretrained / folder / "config.yml").read_text())["name"]
        assert record["agent_runs"][folder] == run and run != folder
    assert {r["policy"] for r in record["rows"]} == {"exact", *folders}


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "ars", "lspi", "lspi_q1", "residual_lspi"])
def test_zoo_file_writes_what_load_hyperparams_reads(tmp_path, algo):
    """:func:`zoo_file` (for files a program writes, e.g. ``tune``'s best.yml) gives back the shipped
    SB3 files' layout, and every file reads back to the same hyperparameters."""
    from train.rl.hyperparams import load_hyperparams, zoo_file

    hp = load_hyperparams(algo)
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump(zoo_file(hp), sort_keys=False))
    assert load_hyperparams(algo, path) == hp
    if algo in ("ppo", "sac", "td3"):
        assert yaml.safe_load(path.read_text()) == yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
