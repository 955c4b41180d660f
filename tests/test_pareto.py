"""The optimum J* in the evaluation, the Pareto front over Q1, and the insulation-life metric:
checked against the theory of scalarised multi-objective optima, hand computations, and
what the controllers compute themselves (exact LQT, certified QP)."""

from __future__ import annotations

import numpy as np
import pytest

from ema_env.config import make_config
from ema_env.insulation import InsulationModel
from train.evaluation import Scenario, evaluate, make_policies
from train.evaluation.optimum import OptimumPool, cache_key, episode_start
from train.pareto import OPTIMUM, pareto_points

BASE = dict(episode_steps=300, initial_state="random", terminal_cost=True, reference="random_steps",
            reference_kwargs={"min_dwell": 0.5, "max_dwell": 1.0})
EPISODES = [Scenario(f"e{i}", "test", dict(BASE), 900_100 + i) for i in range(2)]


# ------------------------------------------------------------------ insulation ageing by hand
def test_montsinger_by_hand():
    """One hour at the class temperature uses 1/20000 of the life; 10 K hotter, twice that."""
    ins = InsulationModel("F", ambient=145.0)
    hour = np.full(3600, 10.0)  # 145 °C + 10 K = 155 °C, class F
    assert ins.consumed(hour, 1.0) == pytest.approx(1 / 20_000, rel=1e-12)
    assert ins.consumed(hour + 10.0, 1.0) == pytest.approx(2 / 20_000, rel=1e-12)
    assert ins.aging_hours(hour, 1.0) == pytest.approx(1.0, rel=1e-12)
    # the extra over ambient: 1/20000 − the hour at 145 °C (2^{−1} as fast)
    assert ins.extra_consumed(hour, 1.0) == pytest.approx(1 / 20_000 - 0.5 / 20_000, rel=1e-12)
    with pytest.raises(ValueError, match="insulation_class"):
        InsulationModel("Z")


# ------------------------------------------------------------------ J* in the evaluation
def test_linear_optimum_is_the_exact_lqt():
    res = evaluate(EPISODES, make_policies(["exact", "paper", "classical"]))
    for r in res["rows"]:
        assert r["J_star_source"] == "exact LQT" and r["J_star_gap"] == 0.0
        assert r["J_ratio"] == pytest.approx(r["J_ratio_exact"], rel=1e-14)
        assert r["J_ratio"] >= 1.0 - 1e-12
    assert all(r["J_ratio"] == 1.0 for r in res["rows"] if r["policy"] == "exact")


def test_abs_optimum_bounds_every_policy_and_is_cached(tmp_path):
    """On the abs model J* is the certified lower bound: no policy is below it, the plan's cost is
    within the gap, and a second evaluation reads it from the cache (the same value, instantly)."""
    pols = make_policies(["exact", "paper", "causal", "classical", "zero"])
    with OptimumPool(workers=0, cache_dir=tmp_path) as pool:
        res = evaluate(EPISODES, pols, env_overrides={"thermal_model": "abs"}, optimum_pool=pool)
    for r in res["rows"]:
        assert r["J_star_source"] == "certified QP" and 0 <= r["J_star_gap"] <= 1e-3
        assert r["J"] >= r["J_star"] * (1 - 1e-12), r
    for star in res["optima"].values():
        assert star.J_star <= star.upper_bound <= star.J_star * (1 + star.gap) * (1 + 1e-12)
        assert star.plan["J"] == pytest.approx(star.upper_bound, rel=1e-9)  # the plan, costed as the env does
    cached = sorted((tmp_path / "optimum").glob("*.json"))
    assert len(cached) == len(EPISODES)
    with OptimumPool(workers=0, cache_dir=tmp_path) as pool:
        again = evaluate(EPISODES, pols, env_overrides={"thermal_model": "abs"}, optimum_pool=pool)
    assert [r["J_star"] for r in again["rows"]] == [r["J_star"] for r in res["rows"]]
    assert {s.seconds for s in again["optima"].values()} == {s.seconds for s in res["optima"].values()}


def test_cache_key_follows_the_problem():
    cfg = make_config(**BASE, thermal_model="abs")
    r, z0 = episode_start(cfg, 3)
    k = cache_key(cfg, r, z0, 1e-3)
    assert k == cache_key(make_config(**BASE, thermal_model="abs"), r.copy(), z0.copy(), 1e-3)
    assert k != cache_key(make_config(**BASE, thermal_model="abs", Q1=1e9), r, z0, 1e-3)
    assert k != cache_key(cfg, r + 1e-12, z0, 1e-3)
    assert k != cache_key(cfg, r, z0, 1e-4)


def test_episode_start_draws_what_the_env_draws():
    import gymnasium as gym

    cfg = make_config(**BASE)
    env = gym.make("EMADegradation-v0", **BASE)
    env.reset(seed=11)
    r, z0 = episode_start(cfg, 11)
    np.testing.assert_array_equal(r, env.unwrapped.reference_trajectory[:, 0])
    np.testing.assert_array_equal(z0, env.unwrapped.state)


# ------------------------------------------------------------------ the front
@pytest.fixture(scope="module")
def abs_front():
    grid = (1e-3, 1e6, 1e8, 1e10)
    pols = make_policies(["exact", "paper", "classical", "causal"])
    with OptimumPool(workers=0) as pool:
        pts = pareto_points(EPISODES, pols, grid, env_overrides={"thermal_model": "abs"}, optimum_pool=pool)
    return grid, pts


def test_front_supports_every_policy(abs_front):
    """J*(q) = min over policies of (x + q·y): no policy's point lies below any supporting line of
    the optimum's front, at any Q1 of the grid (up to the certified gap)."""
    grid, pts = abs_front
    J_star = {p["Q1"]: p["J_star"] for p in pts if p["policy"] == OPTIMUM}
    gap = max(p["J_star_gap"] for p in pts if p["policy"] == OPTIMUM)
    assert gap <= 1e-3
    for p in pts:
        for q in grid:
            assert p["tracking_input"] + q * p["degradation"] >= J_star[q] * (1 - 1e-12), (p["policy"], p["Q1"], q)


def test_front_is_monotone_in_q1(abs_front):
    """A scalarised optimum trades more tracking for less degradation as the weight grows:
    x(q) non-decreasing and y(q) non-increasing (up to the gap)."""
    grid, pts = abs_front
    front = sorted((p for p in pts if p["policy"] == OPTIMUM), key=lambda p: p["Q1"])
    x = [p["tracking_input"] for p in front]
    y = [p["degradation"] for p in front]
    tol = 2e-3 * max(x)
    assert all(b >= a - tol for a, b in zip(x, x[1:])), x
    assert all(b <= a * (1 + 2e-3) for a, b in zip(y, y[1:])), y


def test_at_vanishing_q1_the_classical_lqt_is_the_optimum(abs_front):
    """With Q1 → 0 the cost no longer sees the winding: the degradation-blind tracker is optimal."""
    _, pts = abs_front
    classical = next(p for p in pts if p["policy"] == "classical" and p["Q1"] == 1e-3)
    opt = next(p for p in pts if p["policy"] == OPTIMUM and p["Q1"] == 1e-3)
    assert classical["J"] == pytest.approx(opt["J_star"], rel=2e-3)
    assert classical["tracking_input"] == pytest.approx(opt["tracking_input"], rel=2e-3)


def test_an_optimum_that_cannot_be_certified_is_listed_with_its_reason(abs_front):
    """The front's points say which episodes have no optimum certified to the tolerance (here: a
    gap tolerance no relaxation meets), with the reason; the lower bound reached is still a bound:
    the exact LQT's J / J* is then at least its J over the plan's cost. Where every optimum is
    certified the list is empty."""
    _, pts = abs_front
    assert all(p["not_certified"] == [] for p in pts if p["policy"] == OPTIMUM)
    pols = make_policies(["exact"])
    with OptimumPool(workers=0, cache_dir=None, gap_tol=1e-14) as pool:
        strict = pareto_points(EPISODES[:1], pols, (1e8,), env_overrides={"thermal_model": "abs"}, optimum_pool=pool)
    opt = next(p for p in strict if p["policy"] == OPTIMUM)
    assert [m["scenario"] for m in opt["not_certified"]] == ["e0@q1=1e8"]
    assert "gap" in opt["not_certified"][0]["reason"] and "above" in opt["not_certified"][0]["reason"]
    exact = next(p for p in strict if p["policy"] == "exact")
    assert exact["J_ratio"] >= exact["J"] / opt["J"] * (1 - 1e-12)
