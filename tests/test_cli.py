"""The ``ema-degradation`` console script, run as the installed script runs it: ``sys.argv`` set
and ``train.cli.main()`` called, in this process (fixture ``run_cli``). A separate process only
where the process matters: the installed script's exit status, and a rerun in a fresh process."""

from __future__ import annotations

import json
import os
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from train.cli import main


@pytest.mark.parametrize("cmd", [[], ["evaluate"], ["compare"], ["reproduce"], ["bench"], ["train"]])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as exc:  # argparse's --help exits 0 after printing
        main([*cmd, "--help"])
    out, err = capsys.readouterr()
    assert exc.value.code == 0, err
    assert out.startswith(f"usage: ema-degradation {' '.join(cmd)}".rstrip() + " ")
    if not cmd:
        assert "evaluate" in out and "compare" in out


def test_console_script_is_installed_and_exits_with_the_status(tmp_path):
    """The installed ``ema-degradation`` script (a process of its own: its exit status is what
    a shell sees) refuses a bad value with status 2 and one line naming the flag and the key."""
    exe = shutil.which("ema-degradation") or str(Path(sys.executable).parent / "ema-degradation")
    p = subprocess.run([exe, "train", "--algo", "td3", "--env-kwargs", "Q1:-1.0", "-o", str(tmp_path / "r")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ema-degradation train: error: "), p.stderr
    assert "--env-kwargs" in p.stderr and "Q1" in p.stderr
    assert not (tmp_path / "r").exists()


def test_python_dash_m_train_exits_with_mains_status(monkeypatch, capsys):
    """``python -m train`` (train/__main__.py) exits with ``main()``'s status."""
    monkeypatch.setattr(sys, "argv", ["ema-degradation", "frobnicate"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_module("train", run_name="__main__")
    assert exc.value.code == 2 and "frobnicate" in capsys.readouterr().err


def test_evaluate_writes_identical_files_when_rerun(tmp_path, run_cli):
    """Run here, then again in a fresh process (another hash seed, nothing cached in memory): the
    same bytes."""
    args = ["evaluate", "--suite", "quick", "--horizon", "200", "--policy", "exact", "paper", "zero",
            "--no-progress", "--out", str(tmp_path / "ev")]
    out = tmp_path / "ev"
    files = ("results.csv", "summary.csv", "results.json")
    code, _, err = run_cli(*args)
    assert code == 0, err
    contents = [[(out / f).read_bytes() for f in files]]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    p = subprocess.run([sys.executable, "-m", "train", *args], capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr
    contents.append([(out / f).read_bytes() for f in files])
    assert contents[0] == contents[1]
    outs = [out]
    data = json.loads((outs[0] / "results.json").read_text())
    assert data["command"].startswith("ema-degradation evaluate")
    assert {r["policy"] for r in data["rows"]} == {"exact", "paper", "zero"}
    assert all(r["steps"] == 200 for r in data["rows"])
    assert "J_ratio" in (outs[0] / "summary.csv").read_text().splitlines()[0]


def test_compare_quick_without_agents(tmp_path, run_cli):
    empty = tmp_path / "agents"
    empty.mkdir()
    code, out, err = run_cli("compare", "--quick", "--horizon", "300", "--agents", str(empty), "--out",
                             str(tmp_path / "c"), "--no-progress")
    assert code == 0, err
    assert "no trained agents found" in out
    assert (tmp_path / "c" / "trajectories_fig2_q1=1e8.png").stat().st_size > 1000
    assert (tmp_path / "c" / "results.csv").exists()
    assert "J / J*" in out


def test_reproduce_short(tmp_path, run_cli):
    """The claims file holds the peak temperatures of the three Q1 runs — recomputed here with a
    single gym env and LQTPolicy — and ``holds`` says whether they decrease."""
    import gymnasium as gym

    import ema_env  # noqa: F401
    from controllers import LQTPolicy

    N = 2000
    code, stdout, err = run_cli("reproduce", "--figure", "2", "--horizon", str(N), "--out", str(tmp_path),
                                "--no-progress")
    assert code == 0, err
    assert (tmp_path / "fig2.png").stat().st_size > 1000
    claims = json.loads((tmp_path / "fig2_claims.json").read_text())["claims"]
    assert set(claims) == {"paper", "exact"}
    for method in ("paper", "exact"):
        peaks = []
        for q1 in (1e2, 1e8, 1e9):
            env = gym.make("EMADegradation-v0", reference="square", reference_kwargs={"amplitude": 1.0, "period": 100.0},
                           episode_steps=N, Q1=q1, terminal_cost=True, observation_dtype=np.float64)
            pol = LQTPolicy(env, method=method)
            obs, info = env.reset(seed=0)
            design = pol.design(env.unwrapped.reference_trajectory)
            peak, done, k = info["state"][5], False, 0
            while not done:  # u in float64 from the design, as the batched engine applies it
                obs, _, term, trunc, info = env.step(np.clip(design.control(k, obs[:6]) / 50.0, -1, 1))
                peak, k, done = max(peak, info["state"][5]), k + 1, term or trunc
            peaks.append(peak)
        c = claims[method]["peak_temperature"]
        np.testing.assert_allclose(list(c["values"].values()), peaks, rtol=1e-9)
        assert c["holds"] == (peaks[0] > peaks[1] > peaks[2])
    assert "peak_temperature decreases with Q1" in stdout


def test_bench_lqt_quick(tmp_path, run_cli):
    """The benchmark's gains agree with its numpy reference, and its storage is the hand count:
    K_k (1×6), M_k⁻¹Bᵀ (1×6) and f_k (1) per stage, 13 float64 = 104 bytes."""
    out = tmp_path / "bench.json"
    code, _, err = run_cli("bench", "lqt", "--quick", "--json", str(out))
    assert code == 0, err
    rep = json.loads(out.read_text())["lqt"]
    assert rep["N"] == 30_000
    assert rep["gain_rel_diff"] <= 1e-9 and rep["feedforward_rel_diff"] <= 1e-9
    assert rep["stored_bytes"] == 30_000 * (6 + 6 + 1) * 8 and rep["stored_bytes_per_stage"] == 104
    assert rep["ratios"]["speedup_vs_numpy"] == pytest.approx(rep["numpy_per_stage_s"] / rep["exact_design_s"])


@pytest.mark.parametrize(
    "args, needle",
    [
        (["evaluate", "--suite", "nope"], "--suite"),
        (["evaluate", "--policy", "lqg"], "--policy"),
        (["evaluate", "--horizon", "ten"], "--horizon"),
        (["evaluate", "--env-kwargs", "thermal_model:'cubic'", "--horizon", "10"], "thermal_model"),
        (["evaluate", "--env-kwargs", "bogus_param:1", "--horizon", "10"], "bogus_param"),
        (["evaluate", "--scenarios", "fig9"], "--scenarios"),
        (["reproduce", "--figure", "4"], "--figure"),
        (["reproduce"], "--figure"),
        (["compare", "--agents", "/nonexistent/agents"], "--agents"),
        (["bench", "gpu"], "which"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_bad_flags_exit_2_and_name_the_flag(args, needle, run_cli):
    code, out, err = run_cli(*args)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ema-degradation") and ": error: " in lines[0], err
    assert needle in err
