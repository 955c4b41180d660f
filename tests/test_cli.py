"""The ``ema-degradation`` console script, run as a user runs it (subprocess)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CLI = [sys.executable, "-m", "train"]


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=env)


@pytest.mark.parametrize("cmd", [[], ["evaluate"], ["compare"], ["reproduce"], ["bench"], ["train"]])
def test_help(cmd):
    p = run(*cmd, "--help")
    assert p.returncode == 0, p.stderr
    assert "usage: ema-degradation" in p.stdout


def test_console_script_is_installed():
    import shutil

    exe = shutil.which("ema-degradation") or str(Path(sys.executable).parent / "ema-degradation")
    p = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "evaluate" in p.stdout and "compare" in p.stdout


def test_evaluate_writes_identical_files_when_rerun(tmp_path):
    args = ["evaluate", "--suite", "quick", "--horizon", "200", "--policy", "exact", "paper", "zero",
            "--no-progress"]
    out = tmp_path / "ev"
    files = ("results.csv", "summary.csv", "results.json")
    contents = []
    for _ in range(2):
        p = run(*args, "--out", str(out))
        assert p.returncode == 0, p.stderr
        contents.append([(out / f).read_bytes() for f in files])
    assert contents[0] == contents[1]
    outs = [out]
    data = json.loads((outs[0] / "results.json").read_text())
    assert data["command"].startswith("ema-degradation evaluate")
    assert {r["policy"] for r in data["rows"]} == {"exact", "paper", "zero"}
    assert all(r["steps"] == 200 for r in data["rows"])
    assert "J_ratio" in (outs[0] / "summary.csv").read_text().splitlines()[0]


def test_compare_quick_without_agents(tmp_path):
    empty = tmp_path / "agents"
    empty.mkdir()
    p = run("compare", "--quick", "--horizon", "300", "--agents", str(empty), "--out", str(tmp_path / "c"),
            "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "no trained agents found" in p.stdout
    assert (tmp_path / "c" / "trajectories_fig2_q1=1e8.png").stat().st_size > 1000
    assert (tmp_path / "c" / "results.csv").exists()
    assert "J / J*" in p.stdout


def test_reproduce_short(tmp_path):
    """The claims file holds the peak temperatures of the three Q1 runs — recomputed here with a
    single gym env and LQTPolicy — and ``holds`` says whether they decrease."""
    import gymnasium as gym

    import ema_env  # noqa: F401
    from controllers import LQTPolicy

    N = 2000
    p = run("reproduce", "--figure", "2", "--horizon", str(N), "--out", str(tmp_path), "--no-progress")
    assert p.returncode == 0, p.stderr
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
    assert "peak_temperature decreases with Q1" in p.stdout


def test_bench_lqt_quick(tmp_path):
    """The benchmark's gains agree with its numpy reference, and its storage is the hand count:
    K_k (1×6), M_k⁻¹Bᵀ (1×6) and f_k (1) per stage, 13 float64 = 104 bytes."""
    out = tmp_path / "bench.json"
    p = run("bench", "lqt", "--quick", "--json", str(out))
    assert p.returncode == 0, p.stderr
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
def test_bad_flags_exit_2_and_name_the_flag(args, needle):
    p = run(*args)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert needle in p.stderr
