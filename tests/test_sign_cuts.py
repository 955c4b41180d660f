"""Sign-pattern cuts of the ``"abs"`` relaxation (:class:`controllers._qp.Cuts`, used by the budget
form of :func:`controllers.optimal.solve_optimal`), against the gym environment's own heat
(``d_{k+1} − A4 d_k`` of its step-by-step simulation) and its own accounting of other plans.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ema_env  # noqa: F401
from controllers import _qp
from controllers.optimal import solve_optimal
from ema_env.model import abs_quadrature


def _env_heat(env, seed, u):
    """The env's heat of each sample of the inputs ``u`` (rad), and its states: ``d_{k+1} − A4 d_k``
    of the env stepped one step at a time (float64 actions of its model)."""
    env.reset(seed=seed)
    core = env.unwrapped
    model = core.config.model
    Z = [np.array(core.state, dtype=np.float64)]
    for a in u:
        Z.append(np.asarray(model.step(Z[-1], float(a)), dtype=np.float64))
    Z = np.array(Z)
    return Z[1:, 5] - float(model.A4[0, 0]) * Z[:-1, 5], Z


def test_cuts_are_exact_at_their_plan_and_below_the_env_heat_of_other_plans():
    N = 60
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random")
    m = env.unwrapped.config.model
    _, ix, iu, iw = map(np.asarray, abs_quadrature(m.params, m.dt, m.abs_panels, m.abs_nodes))
    rng = np.random.default_rng(4)
    limit = env.unwrapped.config.action_limit
    grouping = _qp.uniform_grouping(N, iw.size, 1)
    # a plan whose current changes sign inside its samples: inputs of alternating sign
    u = limit * 0.3 * np.sign(np.sin(1.7 * np.arange(N))) * rng.uniform(0.2, 1.0, N)
    heat, Z = _env_heat(env, 5, u)
    cuts, est, n = _qp.refine_cuts(grouping, _qp.Cuts.none(), Z[:-1, :5], u, ix, iu, iw, np.ones(N), 0.0)
    assert est > 0.0 and n == cuts.n > N // 4  # the one-group relaxation misses heat: cuts are added
    k = grouping.groups()[0][cuts.group]
    at_plan = np.einsum("cj,cj->c", cuts.G, Z[k, :5]) + cuts.h * u[k]
    assert at_plan == pytest.approx(heat[k], rel=1e-9, abs=1e-15)  # exact where they were cut
    for trial in range(5):  # valid everywhere: below the heat of any other plan
        v = np.clip(u + limit * 0.2 * rng.standard_normal(N), -limit, limit) if trial else -u
        heat_v, Zv = _env_heat(env, 5, v)
        cut_v = np.einsum("cj,cj->c", cuts.G, Zv[k, :5]) + cuts.h * v[k]
        assert np.all(cut_v <= heat_v[k] + 1e-15)
        assert np.any(cut_v < heat_v[k] * (1 - 1e-3))  # and not the heat itself elsewhere
    # a second refinement at the same plan adds nothing: the cuts already see its heat
    again, est2, n2 = _qp.refine_cuts(grouping, cuts, Z[:-1, :5], u, ix, iu, iw, np.ones(N), 1e-9 * est)
    assert n2 == 0 and again is cuts and est2 < 1e-9 * est


def test_budget_form_on_abs_refines_by_cuts_and_its_bound_holds_against_the_env():
    """A binding budget on a hot winding (a heat price of ~1e4 per s of ageing): the relaxation is
    refined by cuts only (one node group per sample), the plan meets the budget in the env's own
    accounting and the bound is below ``J₀ + μ (A − B)`` of perturbed plans (weak duality)."""
    N = 400
    kw = dict(thermal_model="abs", episode_steps=N, initial_state="random", init_kwargs={"d": 20.0},
              terminal_cost=True, reference="sine")
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=11)
    m = env.unwrapped.config.model
    d0 = float(env.unwrapped.state[5])
    free = solve_optimal(env)
    # without current the winding ages dt Σ (2^{A4^{k+1} d0 / 10} − 1): the least ageing on abs
    floor = m.dt * np.sum(2.0 ** (d0 * m.A4[0, 0] ** np.arange(1, N + 1) / 10.0) - 1.0)
    B = floor + 0.5 * (free.ageing - floor)
    res = solve_optimal(env, life_budget=B)
    assert res.gap <= 1e-3 and res.ageing <= B
    assert res.n_groups == N and res.history[-1]["n_cuts"] > 0
    mu = res.life_multiplier
    assert mu > 0.0
    limit = env.unwrapped.config.action_limit
    rng = np.random.default_rng(3)

    def cost_and_ageing(u):
        env.reset(seed=11)
        J = A = 0.0
        for a in u:
            _, rew, _, _, info = env.step(np.array([a / limit], dtype=np.float32))
            J -= float(rew)
            A += info["ageing"]
        return J, A

    J, A = cost_and_ageing(res.u)
    assert A <= B and J == pytest.approx(res.upper_bound, rel=1e-6)
    for scale in (1e-3, 1e-2, 1e-1):
        J, A = cost_and_ageing(np.clip(res.u + scale * limit * rng.standard_normal(N), -limit, limit))
        assert J + mu * (A - B) >= res.lower_bound


def test_budget_form_falls_back_to_splits_where_the_solver_fails_with_cuts(monkeypatch):
    """Where Clarabel fails on every QP with cuts (here made to, by a stand-in that reports
    ``NumericalError`` for them), the budget form is solved by splits and still certified."""
    import types

    import controllers.optimal as optimal

    real = optimal._clarabel
    calls = {"cuts": 0, "splits": 0}

    def failing_with_cuts(qp, settings):
        if qp.cut_group is not None:
            calls["cuts"] += 1
            sol, info, setup, nnz = real(qp, settings)
            return types.SimpleNamespace(status="SolverStatus.NumericalError", x=sol.x, z=sol.z, obj_val=sol.obj_val,
                                         obj_val_dual=sol.obj_val_dual), \
                types.SimpleNamespace(res_primal=1.0, res_dual=1.0, iterations=info.iterations,
                                      solve_time=info.solve_time, gap_rel=1.0), setup, nnz
        calls["splits"] += 1
        return real(qp, settings)

    N = 200
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   init_kwargs={"d": 20.0}, terminal_cost=True, reference="sine")
    env.reset(seed=12)
    free = solve_optimal(env)
    monkeypatch.setattr(optimal, "_clarabel", failing_with_cuts)
    B = 0.999 * free.ageing
    res = solve_optimal(env, life_budget=B)
    assert calls["cuts"] > 0 and calls["splits"] > 0
    assert all("n_cuts" not in h for h in res.history)  # the result is the splits' solve
    assert res.gap <= 1e-3 and res.ageing <= B and res.n_groups > N
