"""``pareto``'s grid of ``Q1``: every value its own points (no two values merged under one name),
and a bad grid refused at the command line before any work."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_checks import assert_user_error, cli

import train.pareto as pareto_module
from train.errors import UsageError
from train.evaluation.policies import make_policies
from train.evaluation.scenarios import Scenario
from train.pareto import pareto_points, pareto_scenarios

EPISODE = Scenario("e0", "heldout", {"episode_steps": 50, "initial_state": "random", "terminal_cost": True,
                                     "reference": "random_steps"}, seed=900000)




def test_close_values_get_distinct_names_and_their_own_q1():
    grid = [1e8, 1.5e8, 2e8]
    scen = pareto_scenarios([EPISODE], grid)
    assert len({s.name for s in scen}) == 3 and len({s.group for s in scen}) == 3
    assert [s.env_kwargs["Q1"] for s in scen] == grid


def test_a_logspace_grid_of_50_values_gives_50_names():
    grid = np.logspace(2, 10, 50)
    scen = pareto_scenarios([EPISODE], grid)
    assert len({s.name for s in scen}) == 50
    assert sorted(s.env_kwargs["Q1"] for s in scen) == sorted(float(q) for q in grid)


def test_the_default_grid_keeps_its_names():
    """The names of the committed results (one digit per decade) are unchanged."""
    scen = pareto_scenarios([EPISODE], [10.0**e for e in range(2, 11)])
    assert [s.group for s in scen] == [f"q1=1e{e}" for e in range(2, 11)]


def test_two_values_under_one_name_are_refused(monkeypatch):
    with pytest.raises(UsageError, match=r"--q1: 100000000.0 is given twice"):
        pareto_scenarios([EPISODE], [1e8, 1e8])
    monkeypatch.setattr(pareto_module, "q1_label", lambda q: f"{q:.0e}")  # a naming that merges 1.5e8 and 2e8
    with pytest.raises(UsageError, match=r"--q1: .* share the name '2e\+08'"):
        pareto_scenarios([EPISODE], [1.5e8, 2e8])


def test_each_point_is_the_evaluation_at_its_own_q1():
    """The points of a close grid equal those of one-value grids (independent runs)."""
    policies = make_policies(["exact"])
    points = pareto_points([EPISODE], policies, [1e8, 1.5e8, 2e8])
    for q in (1e8, 1.5e8, 2e8):
        alone = pareto_points([EPISODE], policies, [q])
        for name in ("exact", "optimum"):
            got = next(p for p in points if p["policy"] == name and p["Q1"] == q)
            want = next(p for p in alone if p["policy"] == name)
            assert got["episodes"] == 1, got
            assert got["J"] == pytest.approx(want["J"], rel=1e-12)
            assert got["degradation"] == pytest.approx(want["degradation"], rel=1e-12)


def test_cli_writes_one_point_per_requested_q1(tmp_path, capsys):
    out = tmp_path / "p"
    code, _, err = cli(["pareto", "--policy", "exact", "--episodes", "1", "--q1", "1e8", "1.5e8", "2e8",
                        "--env-kwargs", "episode_steps:50", "--no-progress", "-o", str(out)], capsys)
    assert code == 0, err
    data = json.loads((out / "pareto.json").read_text())
    for name in ("exact", "optimum"):
        pts = [p for p in data["points"] if p["policy"] == name]
        assert [p["Q1"] for p in pts] == [1e8, 1.5e8, 2e8]
        assert all(p["episodes"] == 1 for p in pts), pts
        js = [p["J"] for p in pts]
        assert js[0] < js[1] < js[2], js  # a higher weight on the same wear costs more


@pytest.mark.parametrize("argv, needles", [
    (["--q1", "-1e8"], ["--q1", "positive", "'-1e8'"]),
    (["--q1", "1e308"], ["--q1", "1e+12", "'1e308'"]),
    (["--q1", "1e40"], ["--q1", "'1e40'"]),
    (["--q1", "1e8", "--q1", "1e9"], ["--q1", "given twice"]),
    (["--q1", "1e8", "1e8"], ["--q1", "given twice"]),
    (["--policy", "exact", "exact"], ["--policy", "'exact' is given twice"]),
    (["--policy", "exact", "--policy", "paper"], ["--policy", "given twice"]),
    (["--env-kwargs", "episode_steps:50", "--env-kwargs", "thermal_model:abs"], ["--env-kwargs", "given twice"]),
])
def test_bad_grids_and_repeated_flags_are_refused_before_any_work(tmp_path, capsys, argv, needles):
    out = tmp_path / "p"
    code, _, err = cli(["pareto", "--episodes", "1", *argv, "--no-progress", "-o", str(out)], capsys)
    assert_user_error(code, err, *needles)
    assert "--agent" not in err
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["evaluate", "compare"])
def test_a_policy_given_twice_is_blamed_on_policy(tmp_path, capsys, cmd):
    out = tmp_path / "o"
    code, _, err = cli([cmd, "--policy", "exact", "exact", "--horizon", "5", "--no-progress", "-o", str(out)], capsys)
    assert_user_error(code, err, "--policy", "'exact' is given twice")
    assert not Path(out).exists()


def test_a_repeated_scenarios_flag_is_refused(capsys):
    code, _, err = cli(["evaluate", "--scenarios", "fig2", "--scenarios", "fig3", "--horizon", "5"], capsys)
    assert_user_error(code, err, "--scenarios", "given twice")
