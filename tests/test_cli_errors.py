"""Bad input at the command line: one line, exit status 2, before any work, nothing written.

Each case is a mistake a new user makes; the checks are on what the user sees (exit status, the
lines on stderr, the files in the output folder), run in-process through the CLI's entry point
``train.cli.main`` (as the console script runs it) or as a subprocess where a real process matters
(locks, kills).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_checks import assert_user_error, cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from train.cli import main

ROOT = Path(__file__).resolve().parents[1]
SAC = ROOT / "train" / "pretrained" / "sac"




# ------------------------------------------------------------------ --env-kwargs, every scenario, up front
@pytest.mark.parametrize("cmd", ["compare", "evaluate"])
@pytest.mark.parametrize(
    "kv, needle",
    [("thermal_model:ABS", "thermal_model"), ("foo:bar", "foo"), ("Q1:", "Q1"), ("dt:1e6", "dt"),
     ("preview_steps:1000000000", "preview_steps"), ("L_tt:1e-300", "L_tt")],
)
def test_env_kwargs_refused_before_any_step(cmd, kv, needle, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = cli([cmd, "--suite", "fig2", "--env-kwargs", kv, "--no-progress", "-o", str(out)], capsys)
    assert_user_error(code, err, needle)
    assert not out.exists()


def test_every_scenario_is_validated_not_only_the_first(capsys, tmp_path):
    """reference_kwargs with a period is valid for Fig. 2's square reference (first) and not for
    Fig. 3's constant one: refused before the Fig. 2 episodes run."""
    code, stdout, err = cli(["evaluate", "--suite", "paper", "--env-kwargs", "reference_kwargs:{'period': 50.0}",
                             "--no-progress", "-o", str(tmp_path / "o")], capsys)
    assert_user_error(code, err, "fig3_q1=1e2", "period")
    assert "evaluated" not in stdout and not (tmp_path / "o").exists()


# ------------------------------------------------------------------ errors during evaluation are reported
def test_policy_that_cannot_be_designed_is_reported_not_available(capsys, tmp_path):
    """T0 = 0 puts the thermal mode on the unit circle: at Q1 = 1e8 and 1e9 the infinite-horizon
    exact design has no accurate stabilising Riccati solution; the others still run."""
    out = tmp_path / "o"
    code, stdout, err = cli(["evaluate", "--suite", "fig2", "--horizon", "50", "--policy", "exact", "exact_inf",
                             "paper", "--env-kwargs", "T0:0.0", "--no-progress", "-o", str(out)], capsys)
    assert code == 0, err
    rows = json.loads((out / "results.json").read_text())["rows"]
    missing = [r for r in rows if not r["available"]]
    assert missing and all(r["policy"] == "exact_inf" and "DAREError" in r["unavailable"] and r["J"] is None
                           and r["J_ratio"] is None for r in missing)
    assert all(r["J"] > 0 for r in rows if r["available"])
    assert "not available" in stdout


def test_zero_denominator_gives_an_undefined_ratio(capsys, tmp_path):
    """Q = 0 and the rest state: the optimum does nothing and costs exactly 0, so J / J_exact is
    undefined (None), not a ZeroDivisionError."""
    out = tmp_path / "o"
    code, _, err = cli(["evaluate", "--suite", "fig2", "--horizon", "20", "--policy", "exact", "zero",
                        "--env-kwargs", "Q:0", "--no-progress", "-o", str(out)], capsys)
    assert code == 0, err
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert all(r["J"] == 0.0 and r["J_ratio"] is None for r in rows)


# ------------------------------------------------------------------ agent folders
def _agent_copy(tmp_path: Path, name: str = "agent") -> Path:
    dst = tmp_path / name
    shutil.copytree(SAC, dst)
    return dst


def _damage(kind: str, folder: Path) -> None:
    if kind == "empty_folder":
        for p in folder.iterdir():
            p.unlink()
    elif kind == "truncated_vecnormalize":
        data = (folder / "vecnormalize.pkl").read_bytes()
        (folder / "vecnormalize.pkl").write_bytes(data[: len(data) // 2])
    elif kind == "empty_vecnormalize":
        (folder / "vecnormalize.pkl").write_bytes(b"")
    elif kind == "random_vecnormalize":
        (folder / "vecnormalize.pkl").write_bytes(np.random.default_rng(0).bytes(300))
    elif kind == "invalid_yaml":
        (folder / "config.yml").write_text("algo: sac\nenv_kwargs: [unclosed\n")
    elif kind == "bad_env_kwargs":
        cfg = yaml.safe_load((folder / "config.yml").read_text())
        cfg["env_kwargs"]["preview_steps"] = -3
        (folder / "config.yml").write_text(yaml.safe_dump(cfg))
    elif kind == "nan_statistics":
        with open(folder / "vecnormalize.pkl", "rb") as fh:
            norm = pickle.load(fh)
        norm.obs_rms.mean[0] = np.nan
        norm.class_attributes, norm.returns = {}, None  # what VecNormalize.__getstate__ drops
        with open(folder / "vecnormalize.pkl", "wb") as fh:
            pickle.dump(norm, fh)
    elif kind == "preview_mismatch":
        cfg = yaml.safe_load((folder / "config.yml").read_text())
        cfg["env_kwargs"]["preview_steps"] = 5
        (folder / "config.yml").write_text(yaml.safe_dump(cfg))
    elif kind == "truncated_model":
        data = (folder / "model.zip").read_bytes()
        (folder / "model.zip").write_bytes(data[:1000])
    else:  # pragma: no cover
        raise AssertionError(kind)


AGENT_DAMAGE = ["empty_folder", "truncated_vecnormalize", "empty_vecnormalize", "random_vecnormalize", "invalid_yaml",
                "bad_env_kwargs", "nan_statistics", "preview_mismatch", "truncated_model"]


@pytest.mark.parametrize("kind", AGENT_DAMAGE)
def test_damaged_agent_folder_is_one_line(kind, capsys, tmp_path):
    folder = _agent_copy(tmp_path)
    _damage(kind, folder)
    out = tmp_path / "o"
    code, _, err = cli(["evaluate", "--agent", str(folder), "--suite", "heldout", "--horizon", "10", "--no-progress",
                        "-o", str(out)], capsys)
    assert_user_error(code, err, "--agent")
    assert not out.exists()


def test_missing_agent_folder(capsys, tmp_path):
    code, _, err = cli(["evaluate", "--agent", str(tmp_path / "nowhere"), "--horizon", "10"], capsys)
    assert_user_error(code, err, "nowhere", "does not exist")


# ------------------------------------------------------------------ output folders, checked first
BAD_OUTPUTS = ["/proc/ema_degradation_test/out", "FILE", "/dev/null"]


@pytest.mark.parametrize("target", BAD_OUTPUTS)
@pytest.mark.parametrize("cmd", [
    ["evaluate", "--suite", "fig3", "--no-progress", "-o"],
    ["compare", "--suite", "fig3", "--no-agents", "--no-progress", "-o"],
    ["reproduce", "--figure", "3", "--no-progress", "-o"],
    ["train", "--algo", "sac", "-n", "100000", "-o"],
])
def test_unusable_output_folder_fails_before_any_work(cmd, target, capsys, tmp_path):
    """The Fig. 3 suite takes minutes and a training longer: a user error must come at once."""
    if target == "FILE":
        target = str(tmp_path / "somefile")
        Path(target).write_text("precious")
    t0 = time.perf_counter()
    code, stdout, err = cli([*cmd, target], capsys)
    assert_user_error(code, err)
    assert "evaluated" not in stdout and "training" not in stdout and "wrote" not in stdout
    assert time.perf_counter() - t0 < 60  # not a timing test: the work alone takes several minutes
    if target.endswith("somefile"):
        assert Path(target).read_text() == "precious"


# ------------------------------------------------------------------ a killed compare
def test_killed_compare_leaves_the_old_folder_and_no_mix(tmp_path, run_cli):
    """A compare killed with SIGKILL (a process of its own) mid-write, then a compare here."""
    out = tmp_path / "c"
    out.mkdir()
    (out / "results.csv").write_text("old results\n")  # an earlier compare's output (its marker says so)
    marker = {"written_by": "ema-degradation compare", "format": 1, "files": ["results.csv"]}
    (out / ".ema-degradation-output.json").write_text(json.dumps(marker))
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen([sys.executable, "-m", "train", "compare", "--suite", "fig3", "--no-agents", "--no-progress",
                             "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    t0 = time.monotonic()
    while not list(tmp_path.glob(".c.partial-*")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    # the old result is intact and alone; the half-written sibling is hidden and marked partial
    assert sorted(p.name for p in out.iterdir()) == [".ema-degradation-output.json", "results.csv"]
    assert (out / "results.csv").read_text() == "old results\n"
    # the next run replaces the folder as a whole and removes the debris
    code, _, err = run_cli("compare", "--suite", "fig2", "--horizon", "50", "--no-agents", "--no-plots",
                           "--no-progress", "-o", str(out))
    assert code == 0, err
    assert not list(tmp_path.glob(".c.*"))
    assert {"results.csv", "summary.csv", "results.json", "timing.json", ".ema-degradation-output.json"} == {
        q.name for q in out.iterdir()}
    assert "old results" not in (out / "results.csv").read_text()


# ------------------------------------------------------------------ small ones
def test_reproduce_method_given_twice(capsys, tmp_path):
    code, _, err = cli(["reproduce", "--figure", "2", "--method", "exact", "exact", "-o", str(tmp_path / "r")], capsys)
    assert_user_error(code, err, "--method", "exact")


def test_compare_quick_with_suite_is_refused(capsys, tmp_path):
    code, _, err = cli(["compare", "--quick", "--suite", "fig3", "-o", str(tmp_path / "c")], capsys)
    assert_user_error(code, err, "--quick", "--suite")


def test_argparse_errors_are_one_line_too(capsys):
    code, _, err = cli(["compare", "--sweet", "default"], capsys)
    assert_user_error(code, err, "--sweet")
    code, _, err = cli(["evaluate", "--horizon", "ten"], capsys)
    assert_user_error(code, err, "--horizon")


def test_debug_shows_the_traceback(capsys, tmp_path):
    code = main(["--debug", "evaluate", "--env-kwargs", "foo:1", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" in err and err.strip().splitlines()[-1].startswith("ema-degradation evaluate")


def test_an_internal_bug_keeps_its_traceback(capsys, monkeypatch):
    import train.cli.evaluate as ev

    def broken(*args, **kwargs):
        raise KeyError("internal")

    monkeypatch.setattr(ev, "evaluate", broken)
    code = main(["evaluate", "--suite", "fig2", "--horizon", "5", "--policy", "zero", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" in err and "KeyError" in err and "please report it" in err


# ------------------------------------------------------------------ property: malformed input never escapes
_KEYS = st.sampled_from(["Q1", "dt", "episode_steps", "thermal_model", "reference", "preview_steps", "T0", "R",
                         "action_limit", "bogus", "init_kwargs", "reference_kwargs", "K_cs", "gamma"])
_VALUES = st.one_of(
    st.sampled_from(["", "-1", "0", "nan", "inf", "1e400", "'abc'", "[1, 2]", "{'a': 1}", "None", "True", "1j",
                     "ABS", "(", "]", "-1e-300", "10**9", "1e9", "'random_steps'", "{'period': -1}"]),
    st.text(alphabet="abcxyz0123456789.-_:=[]{}()'\" ", max_size=12),
)


def _assert_run_or_clean_refusal(code, err, out):
    """A valid run (exit 0) or one line and exit 2, never a traceback; on exit 2 nothing at ``out``."""
    assert code in (0, 2), err
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and ": error: " in err
        assert not out.exists()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=_KEYS, value=_VALUES, sep=st.sampled_from([":", "="]))
def test_malformed_env_kwargs_never_escape(key, value, sep, capsys, tmp_path_factory):
    """Whatever ``--env-kwargs`` holds: either a valid run (exit 0) or one line and exit 2, never a
    traceback; on exit 2 the output folder is not created."""
    out = tmp_path_factory.mktemp("o") / "out"
    code = main(["evaluate", "--suite", "fig2", "--horizon", "3", "--policy", "exact", "zero", "--no-progress",
                 "--env-kwargs", f"{key}{sep}{value}", "-o", str(out)])
    _, err = capsys.readouterr()
    _assert_run_or_clean_refusal(code, err, out)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["gamma", "batch_size", "learning_rate", "policy_kwargs", "tau", "buffer_size",
                            "train_freq", "gradient_steps", "ent_coef", "normalize", "n_envs", "bogus",
                            "env_kwargs", "noise_std", "reward_scale"]),
       value=_VALUES)
def test_malformed_hyperparams_never_escape(key, value, capsys, tmp_path_factory):
    """Whatever ``--hyperparams`` holds: a run (exit 0) or one line and exit 2 with no run folder."""
    out = tmp_path_factory.mktemp("r") / "run"
    code = main(["train", "--algo", "sac", "-n", "32", "--hyperparams", f"{key}:{value}", "learning_starts:1000",
                 "--env-kwargs", "episode_steps:16", "--eval-freq", "0", "--eval-episodes", "1", "--test-episodes", "0",
                 "--verbose", "0", "-o", str(out)])
    _, err = capsys.readouterr()
    _assert_run_or_clean_refusal(code, err, out)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(AGENT_DAMAGE), extra=st.binary(max_size=64))
def test_malformed_agent_folders_never_escape(kind, extra, capsys, tmp_path_factory):
    base = tmp_path_factory.mktemp("a")
    folder = _agent_copy(base)
    _damage(kind, folder)
    if extra and kind not in ("empty_folder", "invalid_yaml"):
        with open(folder / "config.yml", "ab") as fh:
            fh.write(extra)
    out = base / "out"
    code = main(["evaluate", "--agent", str(folder), "--suite", "heldout", "--horizon", "5", "--no-progress",
                 "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
