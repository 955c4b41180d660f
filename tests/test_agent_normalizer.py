"""An agent folder's ``vecnormalize.pkl`` must be the one its ``config.yml`` describes.

A swapped or edited pickle of the right shape used to run silently with the wrong statistics. The
checks here are against facts established independently of the loader: the settings and the
shape of the other shipped pickle (read with ``pickle`` here), a sha256 of the statistics
computed here from the documented definition, the files the trainer actually writes.
"""

from __future__ import annotations

import hashlib
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_checks import assert_user_error, cli
from fast_training import fast_hyperparams_file

from train.cli import main
from train.rl.agents import AgentLoadError, find_agents, load_agent

PRETRAINED = Path(__file__).resolve().parents[1] / "train" / "pretrained"
KEY = "vecnormalize_sha256"
SETTINGS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")


def _read_pickle(path: Path):
    with open(path, "rb") as fh:
        return pickle.load(fh)


def _write_pickle(norm, path: Path) -> None:
    norm.class_attributes, norm.returns = {}, None  # what VecNormalize.__getstate__ drops
    with open(path, "wb") as fh:
        pickle.dump(norm, fh)


def _sha256(norm) -> str:
    """The documented fingerprint, computed here: norm_obs, clip_obs and epsilon, then the
    observation mean, var and count as float64 bytes."""
    state = vars(norm)
    h = hashlib.sha256()
    h.update(b"norm_obs=%d;" % bool(state["norm_obs"]))
    h.update(np.array([state["clip_obs"], state["epsilon"]], dtype=np.float64).tobytes())
    h.update(b"obs_rms:")
    rms = state.get("obs_rms")
    if rms is not None:
        for a in (rms.mean, rms.var, rms.count):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _config(folder: Path) -> dict:
    return yaml.safe_load((folder / "config.yml").read_text())


def _set_config(folder: Path, **changes) -> None:
    cfg = _config(folder)
    for k, v in changes.items():
        if v is None:
            cfg.pop(k, None)
        else:
            cfg[k] = v
    (folder / "config.yml").write_text(yaml.safe_dump(cfg, sort_keys=False))


@pytest.fixture()
def sac(tmp_path) -> Path:
    folder = tmp_path / "sac"
    shutil.copytree(PRETRAINED / "sac", folder)
    return folder


def _same_shape_other_agent() -> Path:
    """Another shipped agent whose pickle has the sac pickle's shape and settings (so that
    neither the shape check nor the settings check can tell them apart)."""
    ref = _read_pickle(PRETRAINED / "sac" / "vecnormalize.pkl")
    for folder in find_agents(PRETRAINED):
        if folder.name == "sac":
            continue
        other = _read_pickle(folder / "vecnormalize.pkl")
        if (other.norm_obs and other.obs_rms.mean.shape == ref.obs_rms.mean.shape
                and all(getattr(other, k) == getattr(ref, k) for k in SETTINGS)
                and not np.array_equal(other.obs_rms.mean, ref.obs_rms.mean)):
            return folder
    raise AssertionError("no other shipped agent with the sac pickle's shape and settings")


# ------------------------------------------------------------------ the shipped agents
def test_every_shipped_agent_records_the_fingerprint_of_its_statistics():
    folders = find_agents(PRETRAINED)
    assert len(folders) >= 10
    for folder in folders:
        assert _config(folder)[KEY] == _sha256(_read_pickle(folder / "vecnormalize.pkl")), folder.name


def test_unmodified_copy_loads_and_acts_like_the_shipped_agent(sac):
    agent = load_agent(sac)
    shipped = load_agent(PRETRAINED / "sac")
    obs = np.random.default_rng(0).uniform(-1, 1, (4, agent.observation_space.shape[0]))
    np.testing.assert_array_equal(agent.predict(obs)[0], shipped.predict(obs)[0])


def _evaluate_is_refused(agent: Path, tmp_path: Path, capsys, *needles: str) -> None:
    """``ema-degradation evaluate --agent agent``: one error line holding ``needles``, exit 2, nothing written."""
    out = tmp_path / "out"
    code, _, err = cli(["evaluate", "--agent", str(agent), "--suite", "heldout", "--horizon", "5", "--no-progress",
                        "-o", str(out)], capsys)
    assert_user_error(code, err, "ema-degradation evaluate: error: ", *needles)
    assert not out.exists()


# ------------------------------------------------------------------ swapped / edited statistics
def test_swapped_vecnormalize_of_another_agent_is_refused(sac, capsys, tmp_path):
    other = _same_shape_other_agent()
    shutil.copyfile(other / "vecnormalize.pkl", sac / "vecnormalize.pkl")
    with pytest.raises(AgentLoadError, match="vecnormalize.pkl") as exc:
        load_agent(sac)
    assert "fingerprint" in str(exc.value) and "swapped or edited" in str(exc.value)
    # at the command line: one line, exit 2, nothing written
    _evaluate_is_refused(sac, tmp_path, capsys, "vecnormalize.pkl", "fingerprint", "--agent")


def test_edited_statistics_are_refused(sac):
    norm = _read_pickle(sac / "vecnormalize.pkl")
    norm.obs_rms.var[3] *= 1.5
    _write_pickle(norm, sac / "vecnormalize.pkl")
    with pytest.raises(AgentLoadError, match=r"vecnormalize\.pkl.*fingerprint"):
        load_agent(sac)


def test_a_folder_without_fingerprint_still_loads(sac):
    """Older runs (and folders of other tools) have no fingerprint: loaded as before."""
    _set_config(sac, **{KEY: None})
    assert KEY not in _config(sac)
    agent = load_agent(sac)
    assert agent.normalizer.norm_obs


# ------------------------------------------------------------------ settings contradicting config.yml
@pytest.mark.parametrize("fingerprint", [True, False], ids=["with_fingerprint", "without_fingerprint"])
def test_norm_obs_false_against_config_true_is_refused(sac, fingerprint, capsys, tmp_path):
    assert _config(sac)["normalize"]["norm_obs"] is True
    norm = _read_pickle(sac / "vecnormalize.pkl")
    norm.norm_obs = False
    _write_pickle(norm, sac / "vecnormalize.pkl")
    if not fingerprint:
        _set_config(sac, **{KEY: None})
    with pytest.raises(AgentLoadError, match="norm_obs") as exc:
        load_agent(sac)
    assert "vecnormalize.pkl" in str(exc.value) and "config.yml" in str(exc.value)
    _evaluate_is_refused(sac, tmp_path, capsys, "norm_obs")


@pytest.mark.parametrize("key, value", [("clip_obs", 5.0), ("epsilon", 1e-4), ("norm_reward", False), ("gamma", 0.9)])
def test_other_settings_contradicting_config_are_refused(sac, key, value):
    """The config.yml records each VecNormalize setting; the pickle (fingerprint removed, so that
    only the settings check can catch it) is edited to another value."""
    _set_config(sac, **{KEY: None})
    norm = _read_pickle(sac / "vecnormalize.pkl")
    assert getattr(norm, key) != value
    setattr(norm, key, value)
    _write_pickle(norm, sac / "vecnormalize.pkl")
    with pytest.raises(AgentLoadError, match=key):
        load_agent(sac)


# ------------------------------------------------------------------ what the trainer writes
def test_trainer_records_the_fingerprint_of_final_and_best(tmp_path, capsys):
    run = tmp_path / "run"
    code = main(["train", "--algo", "ppo", "-n", "192", "-o", str(run),
                 "--hyperparams-file", str(fast_hyperparams_file("ppo", tmp_path)), "--n-envs", "2",
                 "--env-kwargs", "episode_steps:50", "--hyperparams", "n_steps:32", "batch_size:32", "n_epochs:2",
                 "policy_kwargs:dict(net_arch=[16, 16])", "--eval-freq", "64", "--eval-episodes", "2",
                 "--test-episodes", "0", "--checkpoint-freq", "64", "--verbose", "0"])
    assert code == 0, capsys.readouterr().err
    for folder in (run, run / "best"):
        assert _config(folder)[KEY] == _sha256(_read_pickle(folder / "vecnormalize.pkl")), folder
        load_agent(folder)
    # the statistics change during training: the final folder's fingerprint is its own
    assert (_read_pickle(run / "vecnormalize.pkl").obs_rms.count
            > _read_pickle(run / "best" / "vecnormalize.pkl").obs_rms.count) == (
        _config(run)[KEY] != _config(run / "best")[KEY])
