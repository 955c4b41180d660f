"""The certified optimum with the insulation ageing term (``Q_life > 0``) and its budget form
(:func:`controllers.optimal.solve_optimal`), against things it did not compute itself: an
L-BFGS-B solve of the condensed problem with a hand-written gradient (forward sensitivities of the
linear model), the gym environment's own step-by-step rewards of other plans and policies, the
Lagrangian relation between the two forms, and the solver of the commit before the ageing term for
``Q_life = 0``.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import scipy.optimize
from rollout import plan_cost

import ema_env  # noqa: F401
from controllers import LQTPolicy
from controllers.optimal import simulate_inputs, solve_optimal
from ema_env.config import make_config

C_AGE = math.log(2.0) / 10.0  # Montsinger: the life halves every 10 K


def _reference(N):
    return np.sin(0.05 * np.arange(N + 1))


def condensed(model, N, z0):
    """``z_k = free_k + Γ_k u`` for the linear model (zero-order hold, as the env steps it)."""
    A, B = model.A, model.B[:, 0]
    free = np.empty((N + 1, 6))
    Gam = np.zeros((N + 1, 6, N))
    free[0] = z0
    for k in range(N):
        free[k + 1] = A @ free[k]
        Gam[k + 1] = A @ Gam[k]
        Gam[k + 1][:, k] += B
    return free, Gam


def cost_and_gradient(u, free, Gam, r, Q, R, Q1, q_life, dt):
    """``J(u) = Σ Q(θ_l,k − r_k)² + R u_k² + Q1 Δd_k² + Q_life dt (e^{c d_{k+1}} − 1)`` and its
    exact gradient, written out by hand (no terminal term)."""
    Z = free + Gam @ u
    N = u.size
    e = Z[:N, 3] - r[:N]
    dd = Z[1:, 5] - Z[:N, 5]
    grow = np.exp(C_AGE * Z[1:, 5])
    J = Q * e @ e + R * u @ u + Q1 * dd @ dd + q_life * dt * np.sum(grow - 1.0)
    g = 2 * Q * (e @ Gam[:N, 3]) + 2 * R * u + 2 * Q1 * (dd @ (Gam[1:, 5] - Gam[:N, 5]))
    g += q_life * dt * C_AGE * (grow @ Gam[1:, 5])
    return J, g


def test_ageing_optimum_against_lbfgsb():
    """Linear model, N = 50, d0 = 20 K, Q_life = 1e6: the ageing changes J by orders of magnitude
    and the plan by ~2 rad; the certified optimum matches an independent L-BFGS-B solve."""
    N, q_life, Q1 = 50, 1e6, 1e2
    cfg = make_config(episode_steps=N, Q_life=q_life, Q1=Q1)
    r = _reference(N)
    z0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 20.0])
    res = solve_optimal(cfg, r, z0)
    assert res.history[0]["ageing_scale"] > 1.0  # the ageing's variables scaled (_qp.ageing_scale)
    free, Gam = condensed(cfg.model, N, z0)
    ubar = cfg.action_limit
    fun = lambda u: cost_and_gradient(u, free, Gam, r, 4000.0, 1.0, Q1, q_life, cfg.model.dt)  # noqa: E731
    ref = scipy.optimize.minimize(fun, np.zeros(N), jac=True, method="L-BFGS-B", bounds=[(-ubar, ubar)] * N,
                                  options={"ftol": 1e-16, "gtol": 1e-10, "maxiter": 20000, "maxcor": 50})
    J_ref = ref.fun
    assert abs(res.upper_bound - J_ref) <= 1e-6 * J_ref
    assert res.lower_bound <= J_ref * (1 + 1e-9)
    assert res.gap <= 1e-3
    # the plan is the ageing-aware one: against the plan of Q_life = 0 it differs by ~2 rad
    plain = solve_optimal(make_config(episode_steps=N, Q1=Q1), r, z0)
    assert np.max(np.abs(res.u - plain.u)) > 1.0
    assert np.max(np.abs(res.u - ref.x)) < 0.05
    J_plain, _ = fun(plain.u)
    assert J_plain > J_ref * (1 + 1e-5)  # the plain plan costs more under the ageing cost
    # the reported ageing is the plan's Σ dt (2^{d/10} − 1)
    Z = free + Gam @ res.u
    assert res.ageing == pytest.approx(cfg.model.dt * np.sum(2.0 ** (Z[1:, 5] / 10.0) - 1.0), rel=1e-9)


def _policy_cost(env, seed, policy):
    obs, _ = env.reset(seed=seed)
    J, done = 0.0, False
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, rew, term, trunc, _ = env.step(action)
        J -= float(rew)
        done = term or trunc
    return J


@pytest.mark.parametrize("thermal_model", ["linear", "abs"])
def test_lower_bound_below_env_rollouts(thermal_model):
    """The certified lower bound is below the env's own accounting of perturbed plans and of the
    exact and classical LQT; its upper bound is the env's cost of the plan."""
    N, seed = 300, 3
    kw = dict(thermal_model=thermal_model, episode_steps=N, Q_life=1e5, initial_state="random",
              init_kwargs={"d": 20.0}, terminal_cost=True)
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=seed)
    assert env.unwrapped.state[5] > 5.0
    res = solve_optimal(env)
    assert res.gap <= 1e-3
    limit = env.unwrapped.config.action_limit
    # the env's float32 action is the plan to within 6e-8 relative: its cost is the UB to 1e-6
    assert plan_cost(env, seed, res.u) == pytest.approx(res.upper_bound, rel=1e-6)
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1e-2, 1e-1):
        u = np.clip(res.u + scale * limit * rng.standard_normal(N), -limit, limit)
        assert plan_cost(env, seed, u) >= res.lower_bound
    for pol in (LQTPolicy(env, method="exact"), LQTPolicy(env, method="classical")):
        assert _policy_cost(env, seed, pol) >= res.lower_bound


def _linear_budget_case(N=200):
    cfg = make_config(episode_steps=N, Q1=1e2)
    r = _reference(N)
    z0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 20.0])
    return cfg, r, z0


def test_budget_active_and_lagrangian():
    """A budget below the plan's free ageing is met with equality, a positive multiplier, and the
    optimum of the Lagrangian (Q_life = μ) minus μ times its ageing is the budget optimum."""
    cfg, r, z0 = _linear_budget_case()
    free = solve_optimal(cfg, r, z0)
    B = free.ageing - 0.01
    res = solve_optimal(cfg, r, z0, life_budget=B)
    assert res.life_budget == B
    assert res.gap <= 1e-3
    assert res.life_multiplier > 0.0
    assert B - 1e-6 <= res.ageing <= B
    J_sim, Z, _ = simulate_inputs(cfg, res.u, r, z0)  # cfg has Q_life = 0: the cost without ageing
    assert res.upper_bound == pytest.approx(J_sim, rel=1e-12)
    assert res.upper_bound > free.upper_bound * 1.001  # the budget costs tracking
    mu = res.life_multiplier
    lag = solve_optimal(make_config(episode_steps=cfg.episode_steps, Q1=1e2, Q_life=mu), r, z0)
    assert lag.ageing == pytest.approx(B, abs=1e-5)
    assert lag.upper_bound - mu * lag.ageing == pytest.approx(res.upper_bound, rel=1e-5)


def test_budget_slack_has_zero_multiplier():
    cfg, r, z0 = _linear_budget_case()
    free = solve_optimal(cfg, r, z0)
    res = solve_optimal(cfg, r, z0, life_budget=free.ageing + 0.5)
    assert res.life_multiplier * 0.5 <= 1e-6 * free.upper_bound
    assert res.upper_bound == pytest.approx(free.upper_bound, rel=1e-6)
    assert res.ageing == pytest.approx(free.ageing, abs=1e-4)


def test_budget_ignores_q_life_of_the_config():
    cfg, r, z0 = _linear_budget_case()
    B = solve_optimal(cfg, r, z0).ageing - 0.01
    a = solve_optimal(cfg, r, z0, life_budget=B)
    b = solve_optimal(make_config(episode_steps=cfg.episode_steps, Q1=1e2, Q_life=1e6), r, z0, life_budget=B)
    assert b.upper_bound == pytest.approx(a.upper_bound, rel=1e-6)


def test_budget_infeasible_refused_with_the_least_ageing():
    cfg, r, z0 = _linear_budget_case()
    with pytest.raises(ValueError, match=r"life_budget=-2 s is infeasible.*least extra ageing reachable is about"):
        solve_optimal(cfg, r, z0, life_budget=-2.0)  # below −N·dt: no temperature reaches it


def _rollout(env, seed, actions=None, policy=None):
    """``(J, Σ info["ageing"])`` of the gym env stepped with ``actions`` (rad) or a policy."""
    obs, _ = env.reset(seed=seed)
    limit = env.unwrapped.config.action_limit
    J, A, k, done = 0.0, 0.0, 0, False
    while not done:
        if policy is not None:
            action, _ = policy.predict(obs, deterministic=True)
        else:
            action = np.array([actions[k] / limit], dtype=np.float32)
        obs, rew, term, trunc, info = env.step(action)
        J -= float(rew)
        A += info["ageing"]
        k += 1
        done = term or trunc
    return J, A


def _abs_budget_env():
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=300, initial_state="random",
                   init_kwargs={"d": 3.0}, terminal_cost=True)
    env.reset(seed=3)
    m = env.unwrapped.config.model
    d0 = env.unwrapped.state[5]
    # heat is never negative on abs: without current d_{k+1} = A4^{k+1} d_0, the least ageing possible
    floor = m.dt * np.sum(2.0 ** (d0 * m.A4[0, 0] ** np.arange(1, 301) / 10.0) - 1.0)
    return env, floor


def test_budget_abs_lagrangian_bound_below_env_rollouts():
    """On abs, a binding budget: the plan meets it in the env's own accounting, and the certified
    bound is below J₀ + μ (A − B) of every other plan and policy (weak duality), so below J₀ of
    every one that meets the budget."""
    env, floor = _abs_budget_env()
    free = solve_optimal(env)
    assert free.ageing > floor
    B = free.ageing - 0.2 * (free.ageing - floor)
    res = solve_optimal(env, life_budget=B)
    mu = res.life_multiplier
    assert res.gap <= 1e-3 and mu > 0.0
    assert res.ageing <= B
    assert res.upper_bound > free.upper_bound * 1.001
    J, A = _rollout(env, 3, res.u)
    assert J == pytest.approx(res.upper_bound, rel=1e-6)
    assert A == pytest.approx(res.ageing, rel=1e-6)
    rng = np.random.default_rng(1)
    limit = env.unwrapped.config.action_limit
    for scale in (1e-3, 1e-2, 1e-1):
        J, A = _rollout(env, 3, np.clip(res.u + scale * limit * rng.standard_normal(300), -limit, limit))
        assert J + mu * (A - B) >= res.lower_bound
    for pol in (LQTPolicy(env, method="exact"), LQTPolicy(env, method="classical")):
        J, A = _rollout(env, 3, policy=pol)
        assert J + mu * (A - B) >= res.lower_bound


def test_budget_at_q1_zero_certified_where_the_first_relaxation_is_far_from_the_model():
    """``Q1 = 0`` on abs: the first grouping (one group per sample) sees far less heat than the
    model (a current ringing inside a sample), so its plan ages ~40 % beyond the budget; the budget
    form refines first and certifies. The plan meets the budget in the env's accounting and the
    bound is below the cost of the MPC that meets the same budget, and of the plan perturbed
    (J₀ + μ (A − B), weak duality)."""
    from controllers.mpc import MPCPolicy

    kw = dict(thermal_model="abs", episode_steps=800, initial_state="random", terminal_cost=True,
              reference="random_steps", Q1=0.0)
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=900003)
    _, A_free = _rollout(env, 900003, policy=MPCPolicy(env))
    B = 0.7 * A_free
    env.reset(seed=900003)
    res = solve_optimal(env, life_budget=B)
    assert res.gap <= 1e-3
    assert res.history[0]["ageing"] > 1.2 * B  # the first relaxation's plan, simulated
    J, A = _rollout(env, 900003, res.u)
    assert A <= B and J == pytest.approx(res.upper_bound, rel=1e-6)
    J_mpc, A_mpc = _rollout(env, 900003, policy=MPCPolicy(env, life_budget=B, budget_period=300))
    assert A_mpc <= B and J_mpc >= res.lower_bound
    rng = np.random.default_rng(2)
    limit = env.unwrapped.config.action_limit
    for scale in (1e-3, 1e-2):
        J, A = _rollout(env, 900003, np.clip(res.u + scale * limit * rng.standard_normal(800), -limit, limit))
        assert J + res.life_multiplier * (A - B) >= res.lower_bound


def test_budget_below_the_ageing_without_current_refused_on_abs():
    env, floor = _abs_budget_env()
    with pytest.raises(ValueError, match=f"life_budget=.* is infeasible.* ages at least {floor:.6g} s"):
        solve_optimal(env, life_budget=floor - 1e-4)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1", True, [1.0]])
def test_life_budget_validated(bad):
    cfg, r, z0 = _linear_budget_case(20)
    with pytest.raises(ValueError, match="life_budget must be None or a finite number"):
        solve_optimal(cfg, r, z0, life_budget=bad)


BEFORE = "3446804"  # the commit before the ageing term entered the optimum


def _solver_before(tmp_path):
    """controllers/optimal.py and _qp.py as they were before the ageing term, as a package."""
    root = Path(__file__).resolve().parents[1]
    pkg = tmp_path / "optimal_before"
    pkg.mkdir()
    for name in ("optimal.py", "_qp.py"):
        try:
            text = subprocess.run(["git", "show", f"{BEFORE}:controllers/{name}"], cwd=root, check=True,
                                  capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError):
            pytest.skip("needs the git history of the repository")
        (pkg / name).write_text(text)
    (pkg / "exact.py").write_text("from controllers.exact import exact_design  # noqa: F401\n")
    (pkg / "__init__.py").write_text("")
    sys.path.insert(0, str(tmp_path))
    try:
        import optimal_before.optimal as old
    finally:
        sys.path.remove(str(tmp_path))
    return old


@pytest.mark.parametrize("thermal_model", ["linear", "abs"])
def test_q_life_zero_is_the_solver_before(tmp_path, thermal_model):
    """With Q_life = 0 the result is the one of the solver before the ageing term, bit for bit."""
    old = _solver_before(tmp_path)
    cfg = make_config(episode_steps=300, thermal_model=thermal_model, terminal_cost=True)
    r = _reference(300)
    z0 = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 3.0])
    new, ref = solve_optimal(cfg, r, z0), old.solve_optimal(cfg, r, z0)
    assert new.lower_bound == ref.lower_bound
    assert new.upper_bound == ref.upper_bound
    assert np.array_equal(new.u, ref.u)
    assert new.life_budget is None and new.life_multiplier is None


def test_bench_ageing_budgets_are_met_and_priced():
    """``bench ageing --quick`` (the cold winding, both models): every case certified to 1e-3; each
    budget form's plan meets its budget (its ageing at most ``B``) with a positive multiplier, and
    its budget is the stated fraction of the ageing of the plan without the term."""
    from train.bench_ageing import BUDGET_FRACTIONS, bench_ageing

    rep = bench_ageing(quick=True)
    rows = rep["cases"]
    assert len(rows) == 2 * 5 and all(r["error"] is None for r in rows)
    for model in ("linear", "abs"):
        mine = [r for r in rows if r["thermal_model"] == model]
        free = next(r for r in mine if r["life_budget"] is None and r["Q_life"] == 0.0)["ageing"]
        budgets = [r for r in mine if r["life_budget"] is not None]
        assert [r["life_budget"] for r in budgets] == pytest.approx([f * free for f in BUDGET_FRACTIONS], rel=1e-12)
        for r in budgets:
            assert r["ageing"] <= r["life_budget"] and r["life_multiplier"] > 0
    assert all(r["gap"] <= 1e-3 for r in rows)


@pytest.mark.parametrize(("name", "q_life", "status"), [("heldout_square_03", 1e3, "InsufficientProgress"),
                                                     ("heldout_random_steps_04", 1e6, None),
                                                     ("heldout_sine_03", 1e7, "polished")])
def test_hard_held_out_episodes_are_certified(name, q_life, status):
    """Three held-out episodes on ``abs`` that Clarabel did not solve: ``square_03`` at ``Q_life = 1e3``
    stops with ``InsufficientProgress`` at every setting of its first solves (their small-residual
    points are certified like any other: the certificate trusts nothing of the solver's),
    ``random_steps_04`` at ``1e6`` ended in ``NumericalError`` with the ageing's variables unscaled,
    and ``sine_03`` at ``1e7`` stayed above the gap after 8 solves at every scale (its plans' currents
    ring inside the node groups) until the plan's polish gave the upper bound. All reach the gap;
    the lower bound is below the env's cost of perturbed plans and of the exact LQT, the upper bound
    the env's cost of the plan."""
    from train.evaluation.scenarios import heldout_scenarios

    sc = next(s for s in heldout_scenarios() if s.name == name)
    kw = {**sc.env_kwargs, "thermal_model": "abs", "Q1": 0.0, "Q_life": q_life}
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=sc.seed)
    res = solve_optimal(env)
    assert res.gap <= 1e-3
    if status == "polished":
        # the plan is a polished one (its cost re-simulated step by step: equal to round-off)
        assert any(abs(h.get("polish_upper_bound", np.inf) - res.upper_bound) <= 1e-9 * res.upper_bound
                   for h in res.history)
    elif status is not None:
        assert any(h["status"] == status for h in res.history)
    assert plan_cost(env, sc.seed, res.u) == pytest.approx(res.upper_bound, rel=1e-6)
    limit = env.unwrapped.config.action_limit
    rng = np.random.default_rng(1)
    for scale in (1e-3, 1e-2):
        u = np.clip(res.u + scale * limit * rng.standard_normal(res.u.size), -limit, limit)
        assert plan_cost(env, sc.seed, u) >= res.lower_bound
    assert _policy_cost(env, sc.seed, LQTPolicy(env, method="exact")) >= res.lower_bound
