"""The receding-horizon controller (:mod:`controllers.mpc`) against the certified full-horizon
optimum (:mod:`controllers.optimal`, Clarabel: a different solver and formulation path), the
environment's own accounting, and itself with the warm start switched off."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from rollout import closed_loop
from stable_baselines3.common.evaluation import evaluate_policy

import ema_env  # noqa: F401
from controllers.mpc import MPCController, MPCPolicy
from controllers.optimal import simulate_inputs, solve_optimal
from ema_env.config import make_config

TIGHT_OSQP = {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True}
TIGHT_CLARABEL = {"tol_gap_rel": 1e-12, "tol_gap_abs": 1e-12, "tol_feas": 1e-12, "iterative_refinement_enable": True}


def _steady_state(model, r):
    M = np.zeros((6, 6))
    M[:5, :5] = model.A1 - np.eye(5)
    M[:5, 5] = model.B1[:, 0]
    M[5, 3] = 1.0
    return np.linalg.solve(M, np.r_[np.zeros(5), r])[:5]


def test_full_horizon_mpc_equals_the_full_horizon_plan_linear():
    """H ≥ N with a shrinking horizon: each step solves the whole remaining problem, so by the
    principle of optimality the closed loop is the full-horizon optimum (here the exact LQT)."""
    N = 25
    r = np.concatenate([np.zeros(3), np.ones(10), -0.5 * np.ones(N - 12)])
    z0 = np.array([0.1, 0.2, 0.3, 0.2, 0.3, 0.02])
    cfg = make_config(thermal_model="linear", episode_steps=N, reference=r, Q1=1e8, terminal_cost=True)
    opt = solve_optimal(cfg, r, z0, solver_settings=TIGHT_CLARABEL)
    ctl = MPCController(cfg, horizon=N, thermal_model="linear", max_iter=100000, osqp_settings=TIGHT_OSQP)
    J, U = closed_loop(ctl, cfg, r, z0)
    np.testing.assert_allclose(U, opt.u, rtol=0, atol=1e-5 * np.abs(opt.u).max())
    assert J == pytest.approx(opt.upper_bound, rel=1e-7)


def test_full_horizon_mpc_equals_the_full_horizon_plan_abs():
    """The abs model where one node group per sample is exact (the current never reverses:
    a stiff load held near a 1-rad steady state): the full-horizon MPC planning with
    ``panels=1`` reproduces the certified optimum."""
    N = 20
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=np.ones(N + 1), Q1=1e2, K_l=10.0,
                      terminal_cost=False)
    r = np.ones(N + 1)
    z0 = np.r_[_steady_state(cfg.model, 1.0), 0.2]
    opt = solve_optimal(cfg, r, z0, panels=1, gap_tol=1e9, solver_settings=TIGHT_CLARABEL)
    assert opt.gap < 1e-9  # the construction: the relaxation is exact along the optimum
    ctl = MPCController(cfg, horizon=N, thermal_model="abs", panels=1, max_iter=100000, osqp_settings=TIGHT_OSQP)
    J, U = closed_loop(ctl, cfg, r, z0)
    np.testing.assert_allclose(U, opt.u, rtol=0, atol=1e-5 * np.abs(opt.u).max())
    assert J == pytest.approx(opt.upper_bound, rel=1e-7)


@pytest.mark.parametrize("thermal", ["abs", "linear"])
def test_closed_loop_cost_never_below_certified_lower_bound(thermal):
    N = 200
    env = gym.make("EMADegradation-v0", thermal_model=thermal, episode_steps=N, initial_state="random",
                   terminal_cost=True, Q1=1e8, observation_dtype=np.float64)
    env.reset(seed=900_001)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    opt = solve_optimal(env)
    for kw in (dict(horizon=10), dict(horizon=40, panels=2), dict(horizon=40, thermal_model="linear")):
        J, _ = closed_loop(MPCController(cfg, **kw), cfg, r, z0)
        # the linear plan with its "tail" terminal reaches the bound here to round-off (1e-14)
        assert J >= opt.lower_bound * (1 - 1e-12)
        assert J <= 1.5 * opt.upper_bound  # and it does control the plant


def test_input_bounds_respected_and_active():
    N = 120
    lim = 0.5
    r = np.concatenate([np.zeros(2), np.ones(N - 1)])
    cfg = make_config(thermal_model="abs", episode_steps=N, reference=r, Q1=1e8, action_limit=lim)
    J, U = closed_loop(MPCController(cfg, horizon=30), cfg, r, np.zeros(6))
    assert np.max(np.abs(U)) <= lim
    assert np.sum(np.abs(U) >= lim * (1 - 1e-9)) >= 3
    assert J >= solve_optimal(cfg, r, np.zeros(6)).lower_bound


def test_warm_start_changes_the_work_not_the_answer():
    N = 150
    env = gym.make("EMADegradation-v0", thermal_model="abs", episode_steps=N, initial_state="random",
                   Q1=1e8, observation_dtype=np.float64)
    env.reset(seed=900_012)
    cfg = env.unwrapped.config
    r, z0 = env.unwrapped.reference_trajectory[:, 0], env.unwrapped.state
    settings = {"eps_abs": 1e-7, "eps_rel": 1e-7}
    warm = MPCController(cfg, horizon=30, warm_start=True, max_iter=20000, osqp_settings=settings)
    cold = MPCController(cfg, horizon=30, warm_start=False, max_iter=20000, osqp_settings=settings)
    Jw, Uw = closed_loop(warm, cfg, r, z0)
    Jc, Uc = closed_loop(cold, cfg, r, z0)
    np.testing.assert_allclose(Uw, Uc, rtol=0, atol=1e-4 * np.abs(Uc).max())
    assert Jw == pytest.approx(Jc, rel=1e-6)
    assert warm.stats()["capped_steps"] == 0 and cold.stats()["capped_steps"] == 0
    assert sum(warm._iters) < 0.7 * sum(cold._iters)


def test_regulate_task():
    N = 300
    env = gym.make("EMADegradation-v0", task="regulate", thermal_model="abs", episode_steps=N,
                   terminal_cost=True, observation_dtype=np.float64)
    env.reset(seed=5)
    cfg, z0 = env.unwrapped.config, env.unwrapped.state
    opt = solve_optimal(env)
    ctl = MPCController(cfg, horizon=30)
    ctl.reset()  # regulate: the reference is zero
    z = z0.copy()
    U = np.empty(N)
    for k in range(N):
        U[k] = ctl.control(k, z)
        z = cfg.model.step(z, U[k])
    J, Z, _ = simulate_inputs(cfg, U, np.zeros(N + 1), z0)
    assert opt.lower_bound <= J <= 1.02 * opt.upper_bound
    np.testing.assert_allclose(Z[-1, 3], opt.z[-1, 3], atol=0.05 * np.abs(z0[3]))  # the same regulation


def test_policy_predict_single_env_equals_controller_and_runs_under_sb3():
    N = 60
    kw = dict(thermal_model="abs", episode_steps=N, initial_state="random", terminal_cost=True,
              observation_dtype=np.float64)
    env = gym.make("EMADegradation-v0", **kw)
    obs, _ = env.reset(seed=3)
    pol = MPCPolicy(env, horizon=20)
    ret, start = 0.0, True
    actions = []
    for _ in range(N):
        a, state = pol.predict(obs, episode_start=np.array([start]))
        assert state is None and a.shape == (1,) and a.dtype == np.float32 and -1 <= a[0] <= 1
        start = False
        actions.append(a[0])
        obs, rew, term, trunc, _ = env.step(a)
        ret += rew
    assert trunc
    # the controller on the same episode (float32 actions: the env applies a·action_limit)
    env.reset(seed=3)
    cfg = env.unwrapped.config
    J, U = closed_loop(MPCController(cfg, horizon=20), cfg, env.unwrapped.reference_trajectory[:, 0],
                       env.unwrapped.state)
    np.testing.assert_allclose(np.array(actions) * cfg.action_limit, U, rtol=0, atol=1e-4 * np.abs(U).max())
    assert -ret == pytest.approx(J, rel=1e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mean, _ = evaluate_policy(MPCPolicy(env, horizon=20), env, n_eval_episodes=1)
    assert np.isfinite(mean) and mean < 0


def test_policy_batched_over_vector_env_rows():
    n, N = 2, 40
    kw = dict(thermal_model="abs", episode_steps=N, initial_state="random", observation_dtype=np.float64)
    vec = gym.make_vec("EMADegradation-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       autoreset_mode="disabled", **kw)
    obs, _ = vec.reset(seed=21)
    refs = [np.array(vec.unwrapped.reference_trajectories[i]) for i in range(n)]
    z0s = obs[:, :6].copy()
    pol = MPCPolicy(vec, horizon=15)
    A = []
    start = np.ones(n, dtype=bool)
    for _ in range(N):
        a, _ = pol.predict(obs, episode_start=start)
        assert a.shape == (n, 1) and a.dtype == np.float32
        start[:] = False
        A.append(a[:, 0])
        obs, *_ = vec.step(a)
    A = np.array(A)
    cfg = make_config(**kw)
    for i in range(n):  # one controller per row gives the same inputs
        _, U = closed_loop(MPCController(cfg, horizon=15), cfg, refs[i], z0s[i])
        np.testing.assert_allclose(A[:, i] * cfg.action_limit, U, rtol=0, atol=1e-4 * np.abs(U).max())
    # and the controller's own batched interface over rows
    ctl = MPCController(cfg, horizon=15)
    ctl.reset(np.stack(refs))
    u = ctl.control(0, z0s)
    assert u.shape == (n,)
    np.testing.assert_allclose(u, A[0] * cfg.action_limit, rtol=0, atol=1e-4 * np.abs(u).max())


def test_bad_arguments_name_the_argument():
    cfg = make_config(thermal_model="abs", episode_steps=20)
    for kwargs, name in [
        (dict(horizon=0), "horizon"), (dict(horizon=2.5), "horizon"), (dict(panels=0), "panels"),
        (dict(panels=801), "panels"), (dict(thermal_model="cubic"), "thermal_model"),
        (dict(terminal="paper"), "terminal"), (dict(max_iter=0), "max_iter"),
        (dict(warm_start="yes"), "warm_start"), (dict(osqp_settings=3), "osqp_settings"),
    ]:
        with pytest.raises(ValueError, match=name):
            MPCController(cfg, **kwargs)
    with pytest.raises(ValueError, match="config"):
        MPCController(object())
    ctl = MPCController(cfg, horizon=5)
    with pytest.raises(RuntimeError, match="reset"):
        ctl.control(0, np.zeros(6))
    with pytest.raises(ValueError, match="reference"):
        ctl.reset(np.ones(10))
    ctl.reset(np.ones(21))
    with pytest.raises(ValueError, match="z"):
        ctl.control(0, np.zeros(5))
    with pytest.raises(RuntimeError, match="k"):
        ctl.control(20, np.zeros(6))
    with pytest.raises(ValueError, match="env"):
        MPCPolicy(object())
