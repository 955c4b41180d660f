"""Aggregation statistics of the RL report against hand computations."""

import numpy as np
import pytest

from train.report import iqm, iqm_ci


def test_iqm_is_mean_of_middle_half():
    x = np.array([10.0, 1.0, 3.0, 2.0, 100.0, 4.0, 5.0, 6.0])  # sorted: 1 2 3 4 5 6 10 100
    assert iqm(x) == pytest.approx(np.mean([3.0, 4.0, 5.0, 6.0]))


def test_iqm_ci_brackets_the_iqm_and_is_reproducible():
    x = np.random.default_rng(0).normal(1.2, 0.1, size=9)
    lo, hi = iqm_ci(x)
    assert lo <= iqm(x) <= hi
    assert (lo, hi) == iqm_ci(x)
    assert iqm_ci(np.array([2.0, 2.0, 2.0])) == (2.0, 2.0)


def test_markdown_of_a_suite_without_held_out_episodes():
    """``report --suite fig2`` has no held-out block: the table still renders, its RMSE and peak
    temperature cells empty, the J / J* cells those of the report (this crashed with KeyError)."""
    from train.report import to_markdown

    stat = lambda v: {"values": [v], "mean": v, "std": 0.0, "iqm": v, "iqm_ci95": [v, v], "best": v}  # noqa: E731
    rep = {"by_thermal_model": {"linear": {
        "analytic": {"exact": {"fig2_q1=1e8": {"J_ratio": 1.0, "rmse": 0.1, "peak_temperature": 0.2}}},
        "agents": {"sac": {"seeds": 1, "fig2_q1=1e8": {"J_ratio": stat(1.234), "rmse": stat(0.1),
                                                        "peak_temperature": stat(0.2)},
                           "timesteps": [100], "wall_time_s": [5.0]}},
    }}}
    md = to_markdown(rep)
    assert "| exact | – | 1 | – | – | – | – |" in md
    assert "| sac (IQM [95 % CI]) | 1 | 1.234 [1.234, 1.234] (best 1.234) | – | – | 100 | 5 |" in md


def test_report_cli_writes_the_tables_and_the_command(tmp_path):
    """``ema-degradation report RUN --suite quick --horizon 60 --no-progress``: report.json and
    report.md, the command as typed, and the agent's held-out ``J / J*`` values are those of the
    evaluation of the loaded agent on the same episodes."""
    import json
    import subprocess
    import sys

    from test_baselines import _train

    from train.evaluation import evaluate, make_policies, select_scenarios

    run = tmp_path / "rl"
    _train("lspi", run, 2 * 40, "n_envs:2", "n_steps:40", env=("preview_steps:5",))
    out = tmp_path / "rep"
    p = subprocess.run([sys.executable, "-m", "train", "report", str(run), "--suite", "quick", "--horizon", "60",
                        "--no-progress", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["command"].startswith("ema-degradation report ") and "--no-progress" in rep["command"]
    assert "lspi (IQM" in (out / "report.md").read_text()
    held = [s for s in select_scenarios("quick", None, 60) if s.group == "heldout"]
    rows = evaluate(held, make_policies([], [str(run)]), progress=False)["rows"]
    expected = np.mean([r["J_ratio"] for r in rows])
    got = rep["by_thermal_model"]["linear"]["agents"]["lspi"]["heldout"]["J_ratio"]["values"]
    assert got == [pytest.approx(expected, rel=1e-9)]
