"""``pareto --objective ageing``: tracking against insulation ageing, the ageing-optimal front.

Checked against the theory of scalarised optima (no policy below a supporting line of the
certified front), hand computations of Montsinger's rule and of the front's chord, the env's own
``info["ageing"]``, and the proxy command's own output (unchanged by the new flags)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from cli_checks import assert_user_error, cli

from ema_env.config import make_config
from train.evaluation.metrics import episode_metrics
from train.evaluation.optimum import Optimum, OptimumPool
from train.evaluation.rollout import Episode
from train.pareto_ageing import (
    ageing_groups,
    ageing_points,
    episode_ageing,
    life_hours,
    plan_run,
    proxy_excess,
)

SMALL = ["--groups", "heldout", "--episodes", "1", "--q1", "1e2", "1e8", "--q-life", "1e2", "1e5",
         "--no-cache", "--no-progress", "--workers", "1"]
#: hours of rated life per second at ambient, class F (155 °C) at 40 °C, 20 000 h: by hand
HOURS_PER_AMBIENT_SECOND = 2.0 ** ((40.0 - 155.0) / 10.0) / 3600.0 / 20_000.0 * 20_000.0


@pytest.fixture(scope="module", params=["linear", "abs"])
def ageing_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("ageing") / request.param
    from train.cli import main

    code = main(["pareto", "--objective", "ageing", *SMALL, "--env-kwargs", "episode_steps:300",
                 f"thermal_model:{request.param}", "-o", str(out)])
    assert code == 0
    return out, json.loads((out / "pareto_ageing.json").read_text())


def test_every_point_is_on_or_above_the_fronts_supporting_lines(ageing_run):
    """``J*(Q_life)`` is a certified lower bound of ``tracking_input + Q_life · ageing`` over every
    policy (``Q1 = 0``): no point of any series lies below a supporting line; the optimum's own
    points are within the certified gap of theirs."""
    _, rec = ageing_run
    pts = rec["points"]
    front = [p for p in pts if p["series"] == "optimum" and p["value"] > 0]
    assert [p["value"] for p in front] == [1e2, 1e5] and all(p["not_certified"] == [] for p in front)
    assert {p["series"] for p in pts} == {"optimum", "proxy", "mpc", "classical"}
    for line in front:
        q, lb = line["value"], line["J_star"]
        assert -1e-9 <= line["J_star_gap"] <= 1e-3
        assert line["tracking_input"] + q * line["ageing"] <= lb * (1 + line["J_star_gap"]) * (1 + 1e-9)
        for p in pts:
            assert p["tracking_input"] + q * p["ageing"] >= lb * (1 - 1e-9), (p["series"], p["policy"], p["value"], q)
    # the left end (Q_life = 0, ageing ignored): nobody tracks better than the exact LQT at Q1 = 0
    left = next(p for p in pts if p["series"] == "optimum" and p["value"] == 0)
    assert all(p["tracking_input"] >= left["tracking_input"] * (1 - 1e-9) for p in pts)


def test_the_rated_life_axis_is_montsingers_rule_by_hand(ageing_run):
    """Hours of rated life = seconds at ambient × 2^{(40 − 155)/10} / 3600 h (class F, 40 °C,
    20 000 h); per 1000 h of operation: × 1000 h over the episode's 3 s."""
    _, rec = ageing_run
    for p in rec["points"]:
        assert p["duration_s"] == pytest.approx(3.0, rel=1e-12)
        assert p["life_hours"] == pytest.approx(p["ageing"] * HOURS_PER_AMBIENT_SECOND, rel=1e-12)
        assert p["life_hours_per_1000h"] == pytest.approx(p["life_hours"] * 1000.0 * 3600.0 / 3.0, rel=1e-12)
    assert life_hours(3600.0) == pytest.approx(2.0**-11.5, rel=1e-12)


def test_the_files_record_the_run_and_the_excess(ageing_run):
    """The folder holds the picture, the points (CSV, JSON with the command and the grids) and the
    excess of every proxy point; the CSV and the JSON carry the same numbers."""
    out, rec = ageing_run
    assert {p.name for p in out.iterdir()} >= {"pareto_ageing.png", "pareto_ageing.csv", "pareto_ageing.json",
                                              "excess.csv", "timing.json"}
    assert (out / "pareto_ageing.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert rec["command"].startswith("ema-degradation pareto --objective ageing")
    assert rec["q_life_grid"] == {"heldout": [1e2, 1e5]} and rec["q1_grid"] == [1e2, 1e8]
    rows = (out / "pareto_ageing.csv").read_text().splitlines()
    assert len(rows) == 1 + len(rec["points"])
    col = rows[0].split(",").index("ageing")
    assert [float(r.split(",")[col]) for r in rows[1:]] == [p["ageing"] for p in rec["points"]]
    assert [(e["policy"], e["Q1"]) for e in rec["excess"]] == [(p, q) for p in ("exact", "paper") for q in (1e2, 1e8)]


# ------------------------------------------------------------------ the headline by hand
def _pt(series, value, x, y, J_star=None, policy=None):
    return {"group": "g", "series": series, "policy": policy or series, "value": value, "tracking_input": x,
            "ageing": y, "J_star": J_star, "life_hours_per_1000h": y * 2.0, "duration_s": 10.0}


def test_the_excess_is_read_on_the_fronts_chord_at_equal_tracking():
    """Front points (10, 5) and (20, 1): at x = 12.5 the chord gives 5 − 4·0.25 = 4; a proxy point
    (12.5, 6) ages 1.5 × as much, 2 s more, i.e. 4 h more at 2 h per second; the supporting lines
    x + q·y ≥ J*(q) bound the front from below there: max((14.9 − 12.5)/1, (23.9 − 12.5)/4) = 2.85.
    A proxy point beyond the front's span gets no excess."""
    pts = [_pt("optimum", 1.0, 10.0, 5.0, J_star=14.9), _pt("optimum", 4.0, 20.0, 1.0, J_star=23.9),
           _pt("proxy", 1e8, 12.5, 6.0, policy="exact"), _pt("proxy", 1e10, 30.0, 0.5, policy="exact")]
    inside, outside = proxy_excess(pts)
    assert inside["front_ageing"] == pytest.approx(4.0, rel=1e-12)
    assert inside["excess_ratio"] == pytest.approx(1.5, rel=1e-12)
    assert inside["excess_hours_per_1000h"] == pytest.approx(4.0, rel=1e-12)
    assert inside["front_ageing_lower"] == pytest.approx(max((14.9 - 12.5) / 1.0, (23.9 - 12.5) / 4.0), rel=1e-12)
    assert inside["front_ageing_lower"] <= inside["front_ageing"]
    assert outside["front_ageing"] is None and outside["excess_ratio"] is None  # beyond the front's span


def test_ageing_of_a_run_without_the_term_is_the_envs_sum():
    """Where ``Q_life = 0`` the metrics have no ``ageing``: it is recovered from ``life_consumed``
    and equals ``Σ info["ageing"]`` of the env stepped by hand."""
    kwargs = dict(episode_steps=400, thermal_model="abs", initial_state="random", Q1=0.0)
    env = gym.make("EMADegradation-v0", **kwargs)
    obs, _ = env.reset(seed=3)
    Z, info_ageing = [env.unwrapped.state.copy()], []
    for k in range(400):
        obs, _, term, trunc, info = env.step(np.array([0.4 * math.sin(k / 20.0)], dtype=np.float32))
        Z.append(env.unwrapped.state.copy())
        info_ageing.append(info["ageing"])
        if term or trunc:
            break
    config = make_config(**kwargs)
    zero = np.zeros(len(info_ageing))
    ep = Episode(Z=np.array(Z), U=zero, r=env.unwrapped.reference_trajectory[:, 0], tracking=zero, input=zero,
                 degradation=zero, delta_d=zero, terminal_tracking=0.0, terminal_degradation=0.0, terminated=False,
                 reason="", seed=3)
    m = episode_metrics(ep, config)
    assert "ageing" not in m
    assert sum(info_ageing) > 0
    assert episode_ageing(m, config) == pytest.approx(sum(info_ageing), rel=1e-9)
    assert episode_ageing({"ageing": 1.25}, config) == 1.25


class _FailingPool:
    """A real pool's optima, except the ``fail``-th submitted: the solver failed (no plan)."""

    def __init__(self, fail: int) -> None:
        self.pool, self.fail, self.keys = OptimumPool(workers=0), fail, []

    def submit(self, config, reference, z0):
        self.keys.append(self.pool.submit(config, reference, z0))
        return len(self.keys) - 1

    def result(self, i):
        if i == self.fail:
            return Optimum(None, None, None, "certified QP", 0.0, "solver failed")
        return self.pool.result(self.keys[i])


def test_an_episode_without_an_optimum_is_left_out_of_every_series():
    """An optimum the solver cannot compute (no plan) at one Q_life removes its episode from every
    series of the group, so that the points are means over the same episodes: the same points as
    a run of the other episode alone."""
    held = ageing_groups(["heldout"], heldout=2)
    run = plan_run(held, (1e8,), (1e3,), {"episode_steps": 100})
    assert [sc.name for sc in run.ageing] == ["heldout_random_steps_00@q_life=1e3", "heldout_random_steps_01@q_life=1e3"]
    pool = _FailingPool(1)
    pts = ageing_points(run, optimum_pool=pool)
    assert {tuple(p["excluded"]) for p in pts} == {("heldout_random_steps_01",)}
    assert all(p["episodes"] == 1 for p in pts if p["tracking_input"] is not None)
    front = next(p for p in pts if p["series"] == "optimum" and p["value"] == 1e3)
    assert front["not_certified"] == [{"scenario": "heldout_random_steps_01@q_life=1e3", "reason": "solver failed"}]
    alone = ageing_points(plan_run({"heldout": held["heldout"][:1]}, (1e8,), (1e3,), {"episode_steps": 100}),
                          optimum_pool=OptimumPool(workers=0))
    key = lambda p: (p["series"], p["policy"], p["value"])  # noqa: E731
    assert {key(p): p["ageing"] for p in pts} == {key(p): p["ageing"] for p in alone}


# ------------------------------------------------------------------ the command line
@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "2e12", "abc"])
def test_bad_q_life_values_are_refused_before_any_work(value, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = cli(["pareto", "--objective", "ageing", "--q-life", "1e2", value, "-o", str(out)], capsys)
    assert_user_error(code, err, "--q-life", "a positive finite number <= 1e+12 (the largest Q_life the env accepts)")
    assert not out.exists()


@pytest.mark.parametrize(("argv", "needles"), [
    (["--q-life", "1e2", "1e2"], ("--q-life", "given twice")),
    (["--q-life", "1e2", "--q-life", "1e3"], ("--q-life", "given twice")),
    (["--env-kwargs", "Q_life:5"], ("--env-kwargs", "Q_life", "--q-life")),
    (["--agent", "somewhere"], ("--agent", "--objective ageing")),
    (["--groups", "fig2"], ("--groups", "invalid choice")),
])
def test_bad_ageing_arguments_are_refused_before_any_work(argv, needles, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = cli(["pareto", "--objective", "ageing", *argv, "-o", str(out)], capsys)
    assert_user_error(code, err, *needles)
    assert not out.exists()


def test_q_life_belongs_to_the_ageing_objective(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = cli(["pareto", "--q-life", "1e2", "-o", str(out)], capsys)
    assert_user_error(code, err, "--q-life applies to --objective ageing only")
    assert not out.exists()


def test_objective_proxy_is_the_pareto_of_before(tmp_path, capsys):
    """``--objective proxy`` (the default) writes what ``pareto`` wrote: the same files and the same
    points, to the bit."""
    small = ["--episodes", "1", "--q1", "1e2", "1e8", "--policy", "exact", "classical", "--env-kwargs",
             "episode_steps:200", "--no-progress", "--no-cache", "--workers", "1"]
    code, _, err = cli(["pareto", *small, "-o", str(tmp_path / "plain")], capsys)
    assert code == 0, err
    code, _, err = cli(["pareto", "--objective", "proxy", *small, "-o", str(tmp_path / "proxy")], capsys)
    assert code == 0, err
    names = sorted(p.name for p in (tmp_path / "plain").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "proxy").iterdir())
    assert "pareto.json" in names and "pareto_ageing.json" not in names
    plain = json.loads(Path(tmp_path / "plain" / "pareto.json").read_text())
    proxy = json.loads(Path(tmp_path / "proxy" / "pareto.json").read_text())
    assert proxy["points"] == plain["points"]
    assert (tmp_path / "proxy" / "pareto.csv").read_text() == (tmp_path / "plain" / "pareto.csv").read_text()
