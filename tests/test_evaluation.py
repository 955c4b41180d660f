"""The evaluation protocol: metrics against the environment's own per-step accounting and a hand
computation, same episodes for every policy, determinism, and the paper's claims on the
reproduced figures."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ema_env  # noqa: F401
from controllers import LQTPolicy, exact_design
from ema_env import EMAModel, make_weights
from train.evaluation import Episode, Scenario, evaluate, make_policies, suite, summarise
from train.reproduce import check_claims, claim_metrics, figure_scenarios, reproduce


def test_suite_is_fixed_and_named():
    s = suite("default")
    names = [x.name for x in s]
    assert len(names) == len(set(names)) == 26
    assert [x.env_kwargs["episode_steps"] for x in s if x.group == "fig2"] == [30_000] * 3
    assert [x.env_kwargs["episode_steps"] for x in s if x.group == "fig3"] == [300_000] * 3
    assert sorted({x.env_kwargs["Q1"] for x in s if x.group != "heldout"}) == [1e2, 1e8, 1e9]
    held = [x for x in s if x.group == "heldout"]
    assert len({x.seed for x in held}) == 20
    assert {x.env_kwargs["reference"] for x in held} == {"random_steps", "square", "sine"}
    assert all(x.env_kwargs["initial_state"] == "random" for x in held)
    assert suite("default") == s  # deterministic construction
    with pytest.raises(ValueError, match="suite must be one of"):
        suite("nope")
    at_q1 = suite("heldout_q1")  # the same 20 episodes, each at the paper's three Q1
    assert len(at_q1) == 60 and {x.group for x in at_q1} == {"heldout_q1=1e2", "heldout_q1=1e8", "heldout_q1=1e9"}
    for x in at_q1:
        twin = next(h for h in held if x.name.startswith(h.name + "_q1="))
        assert x.seed == twin.seed and x.env_kwargs == {**twin.env_kwargs, "Q1": x.env_kwargs["Q1"]}
        assert x.group == f"heldout_q1={x.name.rsplit('=', 1)[1]}"
    rows = [{"policy": "p", "scenario": x.name, "group": x.group, "J": float(i), "available": True}
            for i, x in enumerate(at_q1)]
    means = {r["scenario"]: r["J"] for r in summarise(rows)}
    assert means == {"heldout_q1=1e2": 9.5, "heldout_q1=1e8": 29.5, "heldout_q1=1e9": 49.5}


def _env_rollout(kwargs, seed, method):
    """The same episode in the gymnasium env, with the cost accumulated from the env's infos.
    (The action is formed in float64 from LQTPolicy's design: ``predict`` returns float32 like
    an SB3 model, which would quantise u at ~1e-8 relative.)"""
    env = gym.make("EMADegradation-v0", **kwargs)
    pol = LQTPolicy(env, method=method)
    obs, info = env.reset(seed=seed)
    design = pol.design(env.unwrapped.reference_trajectory)
    states, us, infos = [info["state"]], [], []
    done, ret, k = False, 0.0, 0
    while not done:
        a = np.clip(design.control(k, obs[:6]) / env.unwrapped.action_limit, -1, 1)
        k += 1
        obs, rew, term, trunc, info = env.step(a)
        ret += rew
        states.append(info["state"])
        us.append(info["u"])
        infos.append(info)
        done = term or trunc
    return ret, np.array(states), np.array(us), infos, env


def test_metrics_equal_env_accounting_and_hand_computation():
    kw = dict(episode_steps=400, reference="sine", reference_kwargs={"period": 2.0}, initial_state="random",
              terminal_cost=True, observation_dtype=np.float64)
    ret, Z, U, infos, env = _env_rollout(kw, seed=5, method="paper")
    res = evaluate([Scenario("s", "test", kw, 5)], make_policies(["paper", "exact"]), keep_trajectories=["s"])
    row = next(r for r in res["rows"] if r["policy"] == "paper")
    traj = res["trajectories"]["s"]["paper"]
    # batched (gemm, einsum) and single-env (gemv) arithmetic: equal to round-off
    np.testing.assert_allclose(traj.Z, Z, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(traj.U, U, rtol=1e-9, atol=1e-10)
    # J is the negated return of the env (terminal term included)
    assert row["J"] == pytest.approx(-ret, rel=1e-10)
    # the terms, from the env's infos and the terminal term by hand
    r = env.unwrapped.reference_trajectory[:, 0]
    Q, R, Q1 = 4000.0, 1.0, 1e8
    m = env.unwrapped.model
    dN = m.A3[0] @ Z[-1, :5] + (m.A4[0, 0] - 1) * Z[-1, 5]
    assert row["J_tracking"] == pytest.approx(sum(i["tracking_cost"] for i in infos) + Q * (Z[-1, 3] - r[-1]) ** 2, rel=1e-10)
    assert row["J_input"] == pytest.approx(R * np.sum(U**2), rel=1e-10)
    assert row["J_degradation"] == pytest.approx(Q1 * np.sum(np.diff(Z[:, 5]) ** 2) + Q1 * dN**2, rel=1e-9)
    assert row["rmse"] == pytest.approx(np.sqrt(np.mean((Z[:, 3] - r) ** 2)), rel=1e-12)
    assert row["peak_temperature"] == pytest.approx(Z[:, 5].max())
    assert row["final_temperature"] == pytest.approx(Z[-1, 5])
    assert row["sum_dd2"] == pytest.approx(np.sum(np.diff(Z[:, 5]) ** 2), rel=1e-12)
    assert row["input_energy"] == pytest.approx(np.sum(U**2) * 0.01, rel=1e-12)
    assert row["saturated_fraction"] == 0.0 and row["ended_early"] == 0.0
    exact = next(r for r in res["rows"] if r["policy"] == "exact")
    assert row["J_ratio"] == pytest.approx(row["J"] / exact["J"])
    assert exact["J_ratio"] == 1.0 and row["J_ratio"] >= 1.0


def test_saturation_and_early_end_are_counted():
    kw = dict(episode_steps=300, reference="constant", action_limit=2.0, Q1=1e2, failure_temperature=0.03,
              terminal_cost=True)
    res = evaluate([Scenario("s", "test", kw, 0)], make_policies(["exact", "zero"]), keep_trajectories=["s"])
    ex = next(r for r in res["rows"] if r["policy"] == "exact")
    t = res["trajectories"]["s"]["exact"]
    assert ex["saturated_fraction"] == pytest.approx(np.mean(np.abs(t.U) >= 2.0 * (1 - 1e-12)))
    assert ex["saturated_fraction"] > 0
    # the heating ends the episode early: winding failure at d > 0.03 K
    assert ex["ended_early"] == 1.0 and t.terminated and t.reason == "winding_failure"
    assert t.Z[-1, 5] > 0.03 and np.all(t.Z[:-1, 5] <= 0.03)
    assert ex["steps"] == len(t.U) < 300


def test_every_policy_runs_on_the_same_episode():
    kw = dict(episode_steps=200, reference="random_steps", initial_state="random", terminal_cost=True)
    res = evaluate([Scenario("s", "test", kw, 11)], make_policies(["exact", "paper", "causal", "zero"]),
                   keep_trajectories=["s"])
    trajs = res["trajectories"]["s"]
    env = gym.make("EMADegradation-v0", **kw)
    env.reset(seed=11)
    ref = env.unwrapped.reference_trajectory[:, 0]
    z0 = env.unwrapped.state
    for t in trajs.values():
        np.testing.assert_array_equal(t.r, ref)
        np.testing.assert_array_equal(t.Z[0], z0)


def test_evaluation_is_deterministic_and_summary_averages():
    scen = suite("quick")[3:6]
    scen = [Scenario(s.name, s.group, {**s.env_kwargs, "episode_steps": 300}, s.seed) for s in scen]
    a = evaluate(scen, make_policies(["exact", "causal"]))["rows"]
    b = evaluate(scen, make_policies(["exact", "causal"]))["rows"]
    assert a == b
    summ = summarise(a)
    held = [s for s in summ if s["scenario"] == "heldout" and s["policy"] == "causal"][0]
    vals = [r["J_ratio"] for r in a if r["policy"] == "causal" and r["group"] == "heldout"]
    assert held["episodes"] == len(vals) and held["J_ratio"] == pytest.approx(np.mean(vals))


def test_abs_override_changes_heating_not_plant():
    """The classical tracker ignores d, so under thermal_model='abs' its plant trajectory is the
    same; the winding only heats (ḋ = R0|i| + T0 d ≥ 0 from d = 0), unlike the linear model."""
    s = [Scenario("s", "test", dict(episode_steps=200, reference="square", reference_kwargs={"period": 1.0}), 0)]
    lin = evaluate(s, make_policies(["classical"]), keep_trajectories=["s"])["trajectories"]["s"]["classical"]
    ab = evaluate(s, make_policies(["classical"]), env_overrides={"thermal_model": "abs"},
                  keep_trajectories=["s"])["trajectories"]["s"]["classical"]
    np.testing.assert_allclose(ab.Z[:, :5], lin.Z[:, :5], rtol=1e-9, atol=1e-12)
    assert np.all(np.diff(ab.Z[:, 5]) >= 0)
    assert np.any(np.diff(lin.Z[:, 5]) < 0)


# --------------------------------------------------------------------- the paper's claims, reproduced
def _synthetic_episode(y: np.ndarray, r: np.ndarray, d: np.ndarray) -> Episode:
    Z = np.zeros((y.size, 6))
    Z[:, 3], Z[:, 5] = y, d
    T = y.size - 1
    zero = np.zeros(T)
    return Episode(Z=Z, U=zero, r=r, tracking=zero, input=zero, degradation=zero, delta_d=np.diff(d),
                   terminal_tracking=0.0, terminal_degradation=0.0, terminated=False, reason="", seed=0)


def test_claim_metrics_on_a_first_order_step_response_by_hand():
    """y = 0.9·(1 − e^{−t/τ}) towards a 1-rad reference: the steady-state error is 0.1 and y first
    enters the 2 % band around its final value at t = τ·ln(0.9/0.02)."""
    dt, tau, N = 0.01, 2.0, 20_000
    t = np.arange(N + 1) * dt
    y = 0.9 * (1.0 - np.exp(-t / tau))
    d = 3.0 * np.sin(np.pi * t / t[-1])  # peak 3 K in the middle
    m = claim_metrics(_synthetic_episode(y, np.ones(N + 1), d), 3, dt)
    assert m["steady_state_error"] == pytest.approx(0.1, rel=1e-6)
    assert m["settling_time"] == pytest.approx(tau * np.log(0.9 / 0.02), abs=dt)
    assert m["peak_temperature"] == pytest.approx(3.0, rel=1e-6)


def test_fig2_claims_hold_on_reproduced_numbers():
    _, _, runs = reproduce(2, ["paper", "exact"])
    for method in ("paper", "exact"):
        claims = check_claims({q1: claim_metrics(t, 2, 0.01) for q1, t in runs[method].items()})
        assert claims["peak_temperature"]["holds"], claims
        assert claims["steady_state_error"]["holds"], claims


def test_fig3_claims_hold_and_the_classical_lqt_heats_more():
    """The paper's Fig. 3 (N = 300000): with both the paper's recursion and the exact optimum,
    larger Q1 → lower peak temperature and Σ Δd², larger steady-state error and settling time; the
    degradation-blind tracker heats more than both at Q1 = 1e8. The engine's trajectory is
    checked against a plain rollout z_{k+1} = A z_k + B u_k of the exact design."""
    scen = figure_scenarios(3)
    res = evaluate(scen, make_policies(["exact", "paper", "classical"]), keep_trajectories=[s.name for s in scen])
    runs = {m: {s.env_kwargs["Q1"]: res["trajectories"][s.name][m] for s in scen} for m in ("exact", "paper")}
    for method in ("exact", "paper"):
        claims = check_claims({q1: claim_metrics(ep, 3, 0.01) for q1, ep in runs[method].items()})
        assert all(c["holds"] for c in claims.values()), claims
        dd2 = [np.sum(np.diff(runs[method][q1].Z[:, 5]) ** 2) for q1 in (1e2, 1e8, 1e9)]
        assert dd2[0] > dd2[1] > dd2[2]
    classical = res["trajectories"]["fig3_q1=1e8"]["classical"]
    for method in ("exact", "paper"):
        assert classical.Z[:, 5].max() > runs[method][1e8].Z[:, 5].max()
    # the batched engine against a straightforward loop, on the first 3000 steps
    m = EMAModel()
    ep = runs["exact"][1e8]
    design = exact_design(m, make_weights("track", Q1=1e8), ep.r)
    z = np.zeros(6)
    for k in range(3000):
        u = float(np.clip(design.f[k, 0] - design.K[k, 0] @ z, -50.0, 50.0))
        z = m.A @ z + m.B[:, 0] * u
    # (atol: after 3000 steps an entry near zero differs by ~1e-12 between summation orders, e.g.
    # numpy 2.4's small matmuls against the engine's; a wrong input would differ by orders more)
    np.testing.assert_allclose(ep.Z[3000], z, rtol=1e-9, atol=1e-10)
