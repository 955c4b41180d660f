"""The shipped table of certified optima J* of the fixed suites (``train/evaluation/optima``):
its entries re-solved by the solver and by the exact LQT, the key that indexes it, the order of
the look-up (table → disk cache → solve), and a first ``compare --quick`` that solves nothing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import controllers.optimal
from controllers._qp import lq_rollout
from controllers.exact import exact_design, optimal_cost
from ema_env.config import make_config
from train.evaluation import optimum as om
from train.evaluation.optimum import (
    DEFAULT_GAP,
    SHIPPED_SUITES,
    SHIPPED_THERMAL_MODELS,
    OptimumPool,
    cache_key,
    episode_start,
    shipped_problems,
    table_path,
)
from train.evaluation.protocol import scenario_configs
from train.evaluation.scenarios import heldout_scenarios
from train.pareto import pareto_scenarios
from train.pareto_ageing import q_life_scenarios, tracking_input

HELD = heldout_scenarios()


def _table(suite: str, model: str) -> dict:
    return json.loads(table_path(suite, model).read_text(encoding="utf-8"))


def _problem(scenario, model: str):
    cfg = scenario_configs([scenario], {"thermal_model": model})[0]
    ref, z0 = episode_start(cfg, scenario.seed)
    return cfg, ref, z0, cache_key(cfg, ref, z0, DEFAULT_GAP)


# ------------------------------------------------------------------ the entries, re-solved
# fast entries (N = 3000, held-out): compare's at its Q1 = 1e8 and pareto's at both ends of its grid
FAST = [("compare", HELD[3]), ("compare", HELD[12]),
        ("pareto", pareto_scenarios([HELD[16]], [1e2])[0]), ("pareto", pareto_scenarios([HELD[7]], [1e10])[0]),
        ("pareto_ageing", q_life_scenarios([HELD[5]], [1e5], "heldout")[0])]


@pytest.mark.parametrize("model", SHIPPED_THERMAL_MODELS)
@pytest.mark.parametrize("suite,scenario", FAST, ids=[f"{s}-{sc.name}" for s, sc in FAST])
def test_fast_entries_are_what_the_solver_certifies(suite, scenario, model):
    """Re-solved with solve_optimal (the settings the table was built with), each entry's
    certified interval [LB, UB] and the new one overlap (both contain the true optimum) and the
    lower bounds agree to the gap tolerance; both are certified."""
    cfg, ref, z0, key = _problem(scenario, model)
    entry = _table(suite, model)["entries"][key]
    assert entry["steps"] == 3000 and entry["scenario"] == scenario.name
    res = controllers.optimal.solve_optimal(cfg, ref, z0, gap_tol=DEFAULT_GAP, **om.SOLVE_SETTINGS)
    lb, ub = entry["lower_bound"], entry["upper_bound"]
    assert -1e-9 <= entry["gap"] <= DEFAULT_GAP and lb <= ub * (1 + 1e-9)  # linear: LB = UB to round-off
    assert res.gap <= DEFAULT_GAP
    assert max(lb, res.lower_bound) <= min(ub, res.upper_bound) * (1 + 1e-9)
    assert res.lower_bound == pytest.approx(lb, rel=DEFAULT_GAP)
    # the plan's metrics that pareto draws are the plan's: its J is the upper bound
    assert entry["plan"]["J"] == pytest.approx(ub, rel=1e-9)
    assert set(entry["plan"]) == set(om.PLAN_METRICS)
    assert set(om.shipped_optima()[key]["solver"]) >= {"clarabel", "numpy", "scipy"}


def test_linear_entries_are_the_exact_lqt():
    """On the linear thermal model the optimum without the input bound is the exact LQT's cost
    (its value function, controllers.exact.optimal_cost, not the QP): every held-out entry is at
    least that, and equal to it to 1e-7 where the LQT's inputs stay inside the bound."""
    cfgs = {}
    checked = equal = 0
    for suite in ("compare", "pareto"):  # (pareto_ageing's optima have the ageing term: not an LQT)
        entries = _table(suite, "linear")["entries"]
        scen = list(HELD) if suite == "compare" else pareto_scenarios(HELD, (1e2, 1e5, 1e8, 1e10))
        for sc in scen:
            cfg = cfgs.setdefault(json.dumps(sc.env_kwargs, sort_keys=True),
                                  scenario_configs([sc], {"thermal_model": "linear"})[0])
            ref, z0 = episode_start(cfg, sc.seed)
            entry = entries[cache_key(cfg, ref, z0, DEFAULT_GAP)]
            J = optimal_cost(cfg.model, cfg.weights, ref, z0)
            assert entry["lower_bound"] >= J * (1 - 1e-9), sc.name
            _, U = lq_rollout(cfg.model, exact_design(cfg.model, cfg.weights, ref), z0, math.inf)
            if np.max(np.abs(U)) < cfg.action_limit:
                assert entry["lower_bound"] == pytest.approx(J, rel=1e-7), sc.name
                assert entry["upper_bound"] == pytest.approx(J, rel=1e-7), sc.name
                equal += 1
            checked += 1
    assert checked == 20 + 80 and equal >= 0.9 * checked


def test_the_tables_cover_the_suites():
    """Every optimum of compare's default suite (quick included) and pareto's grid, on both
    thermal models, is in the table, certified, under the scenario's name."""
    for suite in SHIPPED_SUITES:
        for model in SHIPPED_THERMAL_MODELS:
            data = _table(suite, model)
            assert data["suite"] == suite and data["thermal_model"] == model and data["gap_tol"] == DEFAULT_GAP
            entries = data["entries"]
            problems = shipped_problems(suite, model)
            assert len(problems) == {"compare": 26, "pareto": 180, "pareto_ageing": 107}[suite]
            missing = [p.scenario for p in problems if p.key not in entries]
            assert missing == [], (suite, model)
            assert {entries[p.key]["scenario"] for p in problems} == {p.scenario for p in problems}
            assert all(om.is_certified(e["lower_bound"], e["upper_bound"], e["gap"], DEFAULT_GAP)
                       for e in entries.values())


def test_the_front_reads_tracking_and_input_from_a_shipped_plan():
    """A shipped plan keeps only PLAN_METRICS; the ageing front takes its J_tracking + J_input as
    J − J_degradation − Q_life · Σ Δa (Σ Δa from life_consumed). On one optimum's plan, against the
    plan's own J_tracking and J_input (the full episode metrics)."""
    sc = q_life_scenarios([HELD[9]], [1e6], "heldout")[0]
    cfg, ref, z0, key = _problem(sc, "abs")
    opt = om.certified_optimum(cfg, ref, z0, DEFAULT_GAP)
    kept = {m: opt.plan[m] for m in om.PLAN_METRICS}
    expected = opt.plan["J_tracking"] + opt.plan["J_input"]
    assert cfg.weights.Q_life * opt.plan["ageing"] > 0.1 * expected  # the ageing term is not negligible
    assert tracking_input(kept, cfg) == pytest.approx(expected, rel=1e-9)
    assert set(om.shipped_optimum(key).plan) == set(om.PLAN_METRICS)


# ------------------------------------------------------------------ the key
BASE = dict(episode_steps=200, initial_state="random", terminal_cost=True, reference="random_steps",
            reference_kwargs={"min_dwell": 0.5, "max_dwell": 1.0}, thermal_model="abs")


def test_the_key_follows_what_defines_the_problem(monkeypatch):
    cfg = make_config(**BASE)
    r, z0 = episode_start(cfg, 5)
    k = cache_key(cfg, r, z0, 1e-3)
    assert k == cache_key(make_config(**BASE), r.copy(), z0.copy(), 1e-3)
    changed = {
        "a reference sample": cache_key(cfg, np.where(np.arange(r.size) == 100, r + 1e-9, r), z0, 1e-3),
        "x0": cache_key(cfg, r, z0 + np.array([0, 0, 0, 1e-12, 0, 0]), 1e-3),
        "Q1": cache_key(make_config(**BASE, Q1=2e8), r, z0, 1e-3),
        "R": cache_key(make_config(**BASE, R=1.5), r, z0, 1e-3),
        "the thermal model": cache_key(make_config(**{**BASE, "thermal_model": "linear"}), r, z0, 1e-3),
        "a model parameter": cache_key(make_config(**BASE, T0=-0.002), r, z0, 1e-3),
        "the action limit": cache_key(make_config(**BASE, action_limit=2.0), r, z0, 1e-3),
        "the terminal cost": cache_key(make_config(**{**BASE, "terminal_cost": False}), r, z0, 1e-3),
        "the gap tolerance": cache_key(cfg, r, z0, 1e-4),
    }
    monkeypatch.setitem(om.SOLVE_SETTINGS, "max_solves", 9)
    changed["max_solves"] = cache_key(cfg, r, z0, 1e-3)
    monkeypatch.setitem(om.SOLVE_SETTINGS, "max_solves", 8)
    monkeypatch.setattr(controllers.optimal, "SOLVER_LADDER", controllers.optimal.SOLVER_LADDER[:-1])
    changed["the solver ladder"] = cache_key(cfg, r, z0, 1e-3)
    monkeypatch.undo()
    assert cache_key(cfg, r, z0, 1e-3) == k
    for what, other in changed.items():
        assert other != k, what
    assert len(set(changed.values())) == len(changed)


def test_the_key_ignores_what_the_optimum_does_not_see():
    """What only a policy sees (its preview, the observation, the sensors' noise, the float type
    of the observation) or the env's termination bound does not change the problem."""
    cfg = make_config(**BASE)
    r, z0 = episode_start(cfg, 5)
    k = cache_key(cfg, r, z0, 1e-3)
    for extra in ({"preview_steps": 7}, {"observation": "output", "sensors": ["theta_l"], "sensor_noise": [1e-3]},
                  {"observation_dtype": "float64"}):
        other = make_config(**BASE, **extra)
        assert cache_key(other, *episode_start(other, 5), 1e-3) == k, extra


# ------------------------------------------------------------------ the look-up
@pytest.fixture
def no_solving(monkeypatch):
    """Any solve started by a pool (or solve_optimal called here) is counted and fails."""
    calls = []

    def refuse(*args, **kwargs):
        calls.append(args)
        raise AssertionError("solved although it should have been looked up")

    monkeypatch.setattr(OptimumPool, "_launch", lambda self, *a: refuse(*a))
    monkeypatch.setattr(controllers.optimal, "solve_optimal", refuse)
    monkeypatch.setattr(controllers, "solve_optimal", refuse)
    return calls


@pytest.fixture
def recorded_origins(monkeypatch):
    """The origin (shipped, cache, solved) of every optimum a pool returns, in order."""
    origins = []
    result = OptimumPool.result

    def recorded(self, key):
        opt = result(self, key)
        origins.append(opt.origin)
        return opt

    monkeypatch.setattr(OptimumPool, "result", recorded)
    return origins


def test_a_shipped_optimum_is_looked_up_not_solved(no_solving, tmp_path):
    cfg, ref, z0, key = _problem(HELD[0], "abs")
    entry = _table("compare", "abs")["entries"][key]
    with OptimumPool(workers=1, cache_dir=tmp_path) as pool:
        opt = pool.result(pool.submit(cfg, ref, z0))
    assert no_solving == [] and opt.origin == "shipped" and not opt.reason
    assert (opt.J_star, opt.upper_bound, opt.gap) == (entry["lower_bound"], entry["upper_bound"], entry["gap"])
    assert opt.plan == entry["plan"] and opt.solver == _table("compare", "abs")["solvers"][entry["solver"]]
    assert not (tmp_path / "optimum").exists()  # nothing written


def test_a_problem_not_in_the_table_is_solved_then_cached(tmp_path):
    """Not in the table (a horizon the suites do not have): solved, written to the disk cache,
    then read from it; with shipped=False even a suite's problem is not taken from the table."""
    short = scenario_configs([HELD[0]], {"thermal_model": "abs", "episode_steps": 150})[0]
    ref, z0 = episode_start(short, HELD[0].seed)
    with OptimumPool(workers=0, cache_dir=tmp_path) as pool:
        opt = pool.result(pool.submit(short, ref, z0))
    assert opt.origin == "solved" and opt.gap <= DEFAULT_GAP
    assert opt.solver["clarabel"] and opt.solver["numpy"] == np.__version__
    files = list((tmp_path / "optimum").glob("*.json"))
    assert [f.stem for f in files] == [cache_key(short, ref, z0, DEFAULT_GAP)]
    with OptimumPool(workers=0, cache_dir=tmp_path) as pool:
        again = pool.result(pool.submit(short, ref, z0))
    assert again.origin == "cache" and again.J_star == opt.J_star
    cfg, ref3, z03, key = _problem(HELD[0], "linear")
    with OptimumPool(workers=0, cache_dir=None, shipped=False) as pool:
        assert pool.lookup(key) is None


def test_an_uncertified_cache_entry_is_solved_again(tmp_path):
    short = scenario_configs([HELD[1]], {"thermal_model": "abs", "episode_steps": 120})[0]
    ref, z0 = episode_start(short, HELD[1].seed)
    path = tmp_path / "optimum" / f"{cache_key(short, ref, z0, DEFAULT_GAP)}.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"J_star": 1.0, "upper_bound": 2.0, "gap": 1.0, "source": "certified QP",
                                "seconds": 0.0, "reason": "", "plan": None}))
    with OptimumPool(workers=0, cache_dir=tmp_path) as pool:
        opt = pool.result(pool.submit(short, ref, z0))
    assert opt.origin == "solved" and opt.gap <= DEFAULT_GAP and opt.J_star > 1.0
    assert json.loads(path.read_text())["gap"] == opt.gap  # replaced by the certified one


@pytest.mark.parametrize("model", SHIPPED_THERMAL_MODELS)
def test_a_first_compare_quick_solves_nothing(model, no_solving, recorded_origins, tmp_path, monkeypatch, run_cli):
    """An empty disk cache, the quick suite: every J* comes from the table (the zero policy alone,
    so that on the linear model too every J* is the pool's, not the exact LQT's episode). Checked
    three ways: no solve started, every optimum the pool returned came from the table, and nothing
    was written to the disk cache (a solve would have cached its result)."""
    monkeypatch.setenv("EMA_DEGRADATION_CACHE", str(tmp_path / "cache"))
    origins = recorded_origins
    code, out, err = run_cli("compare", "--quick", "--no-progress", "--no-agents", "--no-plots", "--policy", "zero",
                             "--env-kwargs", f"thermal_model:{model}", "--out", tmp_path / "out")
    assert code == 0, err
    assert no_solving == [] and origins == ["shipped"] * 8
    rows = json.loads((tmp_path / "out" / "results.json").read_text())["rows"]
    entries = _table("compare", model)["entries"]
    by_name = {v["scenario"]: v for v in entries.values()}
    assert len(rows) == 8
    for row in rows:
        assert row["J_star"] == by_name[row["scenario"]]["lower_bound"] and row["J_star_source"] == "certified QP"
    assert not (tmp_path / "cache").exists()


def test_a_first_ageing_front_solves_nothing(no_solving, recorded_origins, tmp_path, monkeypatch, run_cli):
    """An empty disk cache, `pareto --objective ageing` on two held-out episodes at two `Q_life`
    of the default grid: every optimum comes from the pareto_ageing table, none is solved or
    cached, and the front's J* are the table's lower bounds."""
    monkeypatch.setenv("EMA_DEGRADATION_CACHE", str(tmp_path / "cache"))
    origins = recorded_origins
    code, out, err = run_cli("pareto", "--objective", "ageing", "--groups", "heldout", "--episodes", "2",
                             "--q-life", "1e3", "1e7", "--q1", "1e2", "1e8", "--env-kwargs", "thermal_model:abs",
                             "--workers", "1", "--no-progress", "-o", tmp_path / "out")
    assert code == 0, err
    assert no_solving == [] and origins == ["shipped"] * 4
    assert not (tmp_path / "cache").exists()
    entries = _table("pareto_ageing", "abs")["entries"]
    stars = {}
    for sc in q_life_scenarios(HELD[:2], [1e3, 1e7], "heldout"):
        stars.setdefault(sc.env_kwargs["Q_life"], []).append(entries[_problem(sc, "abs")[3]]["lower_bound"])
    points = json.loads((tmp_path / "out" / "pareto_ageing.json").read_text())["points"]
    front = {p["value"]: p["J_star"] for p in points if p["series"] == "optimum" and p["value"] > 0}
    assert front == pytest.approx({q: float(np.mean(v)) for q, v in stars.items()}, rel=1e-12)


# ------------------------------------------------------------------ the command
def _copy_table(tmp_path, suite: str, model: str, keep) -> tuple[dict, object]:
    """A copy of a shipped table in tmp_path with only the entries ``keep(entry)`` selects."""
    data = _table(suite, model)
    data["entries"] = {k: e for k, e in data["entries"].items() if keep(e)}
    path = tmp_path / table_path(suite, model).name
    path.write_text(json.dumps(data))
    return data, path


def test_check_re_solves_and_catches_a_wrong_entry(tmp_path, run_cli):
    """`optima check` re-solves the entries drawn: an intact one agrees, one whose bounds were
    moved by 1 % (still a consistent, certified-looking pair) is a mismatch, and the problems of
    the suite without an entry are listed; exit status 1."""
    data, path = _copy_table(tmp_path, "compare", "linear",
                             lambda e: e["scenario"] in ("heldout_sine_01", "heldout_square_03"))
    key = next(k for k, e in data["entries"].items() if e["scenario"] == "heldout_square_03")
    data["entries"][key]["lower_bound"] *= 1.01
    data["entries"][key]["upper_bound"] *= 1.01
    path.write_text(json.dumps(data))
    code, out, err = run_cli("optima", "check", "--suite", "compare", "--thermal-model", "linear", "--dir", tmp_path,
                             "--sample", "all", "--max-steps", "3000")
    assert code == 1, err
    lines = {line.split(":")[0]: line for line in out.splitlines()}
    assert ": ok (" in lines["compare linear heldout_sine_01"]
    assert "MISMATCH" in lines["compare linear heldout_square_03"]
    assert "the certified intervals do not overlap" in lines["compare linear heldout_square_03"]
    assert "compare linear fig3_q1=1e9: missing from the table" in out
    assert "optima check: 2 re-solved, 1 agree; 25 problem(s)" in out


def test_check_of_the_shipped_table_agrees(run_cli):
    code, out, err = run_cli("optima", "check", "--suite", "pareto", "--thermal-model", "abs", "--sample", "2",
                             "--max-steps", "3000", "--seed", "3")
    assert code == 0, out + err
    assert "optima check: 2 re-solved, 2 agree; 0 problem(s)" in out


def test_build_solves_only_what_it_does_not_have(tmp_path, monkeypatch, run_cli):
    """A table missing one entry and an empty disk cache: `optima build` keeps the other 25 as
    they are, solves that one (and caches it) and writes the complete table again."""
    monkeypatch.setenv("EMA_DEGRADATION_CACHE", str(tmp_path / "cache"))
    full = _table("compare", "abs")
    gone = next(k for k, e in full["entries"].items() if e["scenario"] == "heldout_random_steps_02")
    (tmp_path / "tables").mkdir()
    _copy_table(tmp_path / "tables", "compare", "abs", lambda e: e["scenario"] != "heldout_random_steps_02")
    code, out, err = run_cli("optima", "build", "--suite", "compare", "--thermal-model", "abs",
                             "--dir", tmp_path / "tables")
    assert code == 0, err
    assert "26 optima (25 from the tables, 0 from the cache, 1 solved)" in out
    new = json.loads((tmp_path / "tables" / "compare_abs.json").read_text())["entries"]
    assert set(new) == set(full["entries"])
    for k, e in full["entries"].items():
        if k != gone:
            assert new[k] == e
    assert new[gone]["lower_bound"] == pytest.approx(full["entries"][gone]["lower_bound"], rel=DEFAULT_GAP)
    assert [f.stem for f in (tmp_path / "cache" / "optimum").glob("*.json")] == [gone]


def test_a_missing_table_is_a_usage_error(tmp_path, run_cli):
    code, out, err = run_cli("optima", "check", "--dir", tmp_path / "none")
    assert code == 2 and out == ""
    assert err.startswith("ema-degradation optima: error: --dir: no table ") and len(err.splitlines()) == 1


@pytest.mark.parametrize("flag, value, accepted", [
    ("--sample", "0", "a positive integer or 'all'"),
    ("--sample", "two", "a positive integer or 'all'"),
    ("--max-steps", "2.5", "a positive integer"),
])
def test_a_bad_count_is_a_usage_error(flag, value, accepted, run_cli):
    code, out, err = run_cli("optima", "check", flag, value)
    assert code == 2 and out == ""
    assert err == f"ema-degradation optima check: error: argument {flag}: expected {accepted}, got {value!r}\n"


def test_a_negative_certified_optimum_is_accepted():
    """With the ageing term on the linear model ``J*`` can be negative (cooling below ambient ages
    less than ambient); such bounds are certified when consistent, as any others."""
    lb, ub = -120.0, -119.99
    gap = (ub - lb) / abs(lb)
    assert om.is_certified(lb, ub, gap, DEFAULT_GAP)
    assert not om.is_certified(lb, ub, gap / 10, DEFAULT_GAP)  # a gap that does not match the bounds
    assert not om.is_certified(ub, lb, gap, DEFAULT_GAP)  # lower above upper
