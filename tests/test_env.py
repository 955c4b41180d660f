"""EMADegradation-v0: API checkers, dynamics and reward by hand, seeding, termination, envelope."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import paper_model as pm
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

# docs/model.md §2 / paper: Q = 4000, R = 1, Q1 = 1e8; action scale 50 rad (env docstring)
PAPER_Q, PAPER_R, PAPER_Q1, ACTION_LIMIT = 4000.0, 1.0, 1e8, 50.0


def _close(actual, desired, rtol=1e-12):
    desired = np.asarray(desired, dtype=float)
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * max(np.abs(desired).max(), 1e-300))


def _u(action, limit=ACTION_LIMIT) -> float:
    """The documented input: u = action_limit · clip(a, -1, 1)."""
    return limit * float(np.clip(np.float64(np.asarray(action).reshape(())), -1.0, 1.0))


# --------------------------------------------------------------------------- API checkers
CHECK_CONFIGS = [
    {},
    {"preview_steps": 4},
    {"task": "regulate"},
    {"thermal_model": "abs"},
    {"observation_dtype": np.float64},
    {"terminal_cost": True, "episode_steps": 30, "reference": "sine"},
    {"reference": np.linspace(0.0, 1.0, 101), "episode_steps": 100, "preview_steps": 3},
]


@pytest.mark.parametrize("kwargs", CHECK_CONFIGS, ids=lambda kw: ",".join(kw) or "default")
def test_env_checkers_pass_without_warnings(make_env, kwargs):
    env = make_env(**kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
        sb3_check_env(env)


@pytest.mark.parametrize("thermal_model", ["linear", "abs"])
def test_failure_observation_stays_in_observation_space(make_env, thermal_model):
    """The step that ends by winding failure overshoots the threshold; its obs is still in the space
    (Gymnasium's passive checker in gym.make would warn otherwise)."""
    env = make_env(failure_temperature=0.01, thermal_model=thermal_model, observation_dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, _ = env.reset(seed=0)
        obs, _, terminated, _, info = env.step(np.ones(1, dtype=np.float32))
    assert terminated and info["state"][5] > 0.01
    assert env.observation_space.contains(obs)


def test_spaces(make_env):
    env = make_env(preview_steps=3)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.observation_space.shape == (6 + 1 + 3,)
    assert env.observation_space.dtype == np.float32
    assert make_env(observation_dtype=np.float64).observation_space.dtype == np.float64


# --------------------------------------------------------------------------- dynamics and reward
TRACK_CASES = [
    ({}, dict(Q=PAPER_Q, R=PAPER_R, Q1=PAPER_Q1, limit=ACTION_LIMIT)),
    (
        {"Q": 123.0, "R": 0.5, "Q1": 1e6, "action_limit": 10.0, "reference": "sine", "R_tt": 0.2, "K_cs": 5e4},
        dict(Q=123.0, R=0.5, Q1=1e6, limit=10.0),
    ),
    ({"thermal_model": "abs", "Q1": 1e9, "reference": "square"}, dict(Q=PAPER_Q, R=PAPER_R, Q1=1e9, limit=ACTION_LIMIT)),
]


@pytest.mark.parametrize("kwargs,w", TRACK_CASES, ids=["paper", "custom", "abs"])
def test_track_reward_and_dynamics_by_hand(make_env, kwargs, w):
    env = make_env(episode_steps=40, **kwargs)
    p = pm.params(**{k: v for k, v in kwargs.items() if k in pm.PAPER_DEFAULTS})
    Ad, Bd = pm.zoh(p)
    obs, info = env.reset(seed=4)
    ref = env.unwrapped.reference_trajectory
    assert ref.shape == (41, 1) and ref.dtype == np.float64
    z = info["state"]
    np.testing.assert_array_equal(z, np.zeros(6))  # track: starts at rest
    rng = np.random.default_rng(0)
    saw_clip = False
    for k in range(40):
        a = rng.uniform(-1.6, 1.6, size=1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        u = _u(a, w["limit"])
        assert info["u"] == u
        assert info["action_clipped"] == bool(abs(a[0]) > 1.0)
        saw_clip |= info["action_clipped"]
        zn = info["state"]
        assert zn.dtype == np.float64 and zn.shape == (6,)
        if kwargs.get("thermal_model") != "abs":
            _close(zn, Ad @ z + Bd[:, 0] * u)
        else:  # plant part exact, temperature tested against solve_ivp in test_model
            _close(zn[:5], Ad[:5, :5] @ z[:5] + Bd[:5, 0] * u)
        r = ref[k, 0]
        U = pm.utility_track(z, zn, u, r, w["Q"], w["R"], w["Q1"])
        assert reward == pytest.approx(-U, rel=1e-12)
        assert info["utility"] == pytest.approx(U, rel=1e-12)
        assert reward == -info["utility"]
        assert info["tracking_cost"] == pytest.approx(w["Q"] * (z[3] - r) ** 2, rel=1e-12, abs=1e-300)
        assert info["input_cost"] == pytest.approx(w["R"] * u**2, rel=1e-12)
        assert info["degradation_cost"] == pytest.approx(w["Q1"] * (zn[5] - z[5]) ** 2, rel=1e-12)
        assert info["delta_d"] == pytest.approx(zn[5] - z[5], rel=1e-12)
        assert info["reference"] == r
        assert info["step"] == k + 1
        # observation: [z, r_{k+1}] (float32 copy)
        np.testing.assert_array_equal(obs[:6], zn.astype(np.float32))
        assert obs[6] == np.float32(ref[k + 1, 0])
        assert terminated is False
        assert truncated is (k == 39)
        assert "terminal_cost" not in info
        z = zn
    assert saw_clip


def test_regulate_reward_with_full_Q(make_env):
    rng = np.random.default_rng(1)
    M = rng.normal(size=(5, 5))
    Q = M @ M.T + np.eye(5)
    R, Q1 = 2.0, 1e7
    env = make_env(task="regulate", Q=Q, R=R, Q1=Q1, episode_steps=25)
    Ad, Bd = pm.zoh(pm.params())
    obs, info = env.reset(seed=2)
    z = info["state"]
    assert np.abs(z[3]) > 0  # regulate starts from a random state by default
    np.testing.assert_array_equal(env.unwrapped.reference_trajectory, np.zeros((26, 1)))
    for _ in range(25):
        a = rng.uniform(-1, 1, size=1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        zn = info["state"]
        _close(zn, Ad @ z + Bd[:, 0] * info["u"])
        U = pm.utility_regulate(z, zn, info["u"], Q, R, Q1)
        assert reward == pytest.approx(-U, rel=1e-12)
        assert info["tracking_cost"] == pytest.approx(z[:5] @ Q @ z[:5], rel=1e-12)
        assert obs[6] == 0.0
        z = zn
    assert truncated


def _phi_track(z, r, S_N, P_N, A3, A4):
    dd = A3 @ z[:5] + (A4 - 1.0) * z[5]
    return S_N * (z[3] - r) ** 2 + P_N * dd**2


@pytest.mark.parametrize(
    "kwargs,S_N,P_N",
    [({}, PAPER_Q, PAPER_Q1), ({"S_N": 50.0, "P_N": 1e5, "Q": 300.0}, 50.0, 1e5)],
    ids=["paper S_N=Q,P_N=Q1", "custom"],
)
def test_terminal_cost_return(make_env, kwargs, S_N, P_N):
    N = 30
    env = make_env(terminal_cost=True, episode_steps=N, reference="step", reference_kwargs={"t_step": 0.1}, **kwargs)
    Q = kwargs.get("Q", PAPER_Q)
    Ad, _ = pm.zoh(pm.params())
    A3, A4 = Ad[5, :5], Ad[5, 5]
    _, info = env.reset(seed=0)
    ref = env.unwrapped.reference_trajectory[:, 0]
    z = info["state"]
    rng = np.random.default_rng(7)
    total_reward, total_U = 0.0, 0.0
    for k in range(N):
        a = rng.uniform(-1, 1, size=1).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(a)
        total_reward += reward
        total_U += pm.utility_track(z, info["state"], info["u"], ref[k], Q, PAPER_R, PAPER_Q1)
        z = info["state"]
        assert ("terminal_cost" in info) == (k == N - 1)
    assert truncated and not terminated
    phi = _phi_track(z, ref[N], S_N, P_N, A3, A4)
    assert phi > 0
    assert info["terminal_cost"] == pytest.approx(phi, rel=1e-10)
    assert total_reward == pytest.approx(-(total_U + phi), rel=1e-12)


def test_terminal_cost_regulate(make_env):
    S_N = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    env = make_env(task="regulate", terminal_cost=True, episode_steps=10, S_N=S_N, P_N=7e4)
    Ad, _ = pm.zoh(pm.params())
    env.reset(seed=3)
    for _ in range(10):
        _, reward, _, truncated, info = env.step(np.array([0.2], dtype=np.float32))
    z = info["state"]
    dd = Ad[5, :5] @ z[:5] + (Ad[5, 5] - 1.0) * z[5]
    phi = z[:5] @ S_N @ z[:5] + 7e4 * dd**2
    assert truncated
    assert info["terminal_cost"] == pytest.approx(phi, rel=1e-10)
    assert reward == pytest.approx(-(info["utility"] + phi), rel=1e-12)


def test_no_terminal_cost_by_default(make_env):
    env = make_env(episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, _, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        assert "terminal_cost" not in info and reward == -info["utility"]
    assert truncated


def test_preview_observation(make_env):
    H, N = 4, 12
    r = np.sin(np.arange(N + 1) * 0.3)
    env = make_env(reference=r, episode_steps=N, preview_steps=H, observation_dtype=np.float64)
    obs, _ = env.reset(seed=0)
    held = np.concatenate([r, np.full(H, r[-1])])  # held at its last value beyond the end
    np.testing.assert_array_equal(obs[6:], held[0 : H + 1])
    for k in range(1, N + 1):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
        np.testing.assert_array_equal(obs[6:], held[k : k + H + 1])


@pytest.mark.parametrize(
    "action,expected_a,clipped",
    [
        (np.array([2.0], dtype=np.float32), 1.0, True),
        (np.array([-3.5], dtype=np.float32), -1.0, True),
        (np.array([1.0], dtype=np.float32), 1.0, False),
        (np.array([-1.0], dtype=np.float32), -1.0, False),
        (np.array([1.0000001]), 1.0, True),
        (0.25, 0.25, False),
        (np.float64(-7.0), -1.0, True),
        (np.array(0.5), 0.5, False),
        ([0.75], 0.75, False),
    ],
)
def test_action_clipping(make_env, action, expected_a, clipped):
    env = make_env(episode_steps=3)
    env.reset(seed=0)
    _, _, _, _, info = env.step(action)
    assert info["u"] == ACTION_LIMIT * expected_a
    assert info["action_clipped"] is clipped
    assert info["input_cost"] == pytest.approx(PAPER_R * (ACTION_LIMIT * expected_a) ** 2, rel=1e-12)


def test_reset_options_set_initial_state(make_env):
    env = make_env(episode_steps=3)
    x0 = [1.5, 0.2, -3.0, 0.2, 4.0]
    obs, info = env.reset(seed=0, options={"x0": x0, "d0": 2.5})
    np.testing.assert_array_equal(info["state"], np.array([*x0, 2.5]))
    np.testing.assert_array_equal(obs[:6], np.array([*x0, 2.5], dtype=np.float32))
    Ad, Bd = pm.zoh(pm.params())
    a = np.array([0.1], dtype=np.float32)
    _, _, _, _, info = env.step(a)
    _close(info["state"], Ad @ np.array([*x0, 2.5]) + Bd[:, 0] * _u(a))
    # d0 alone, as an array of one element
    _, info = env.reset(options={"d0": np.array([0.5])})
    np.testing.assert_array_equal(info["state"], [0, 0, 0, 0, 0, 0.5])


@pytest.mark.parametrize("N_cl,N_cm", [(1.0, 1.0), (2.0, 1.5)])
def test_random_initial_state(make_env, N_cl, N_cm):
    """initial_state="random": θ_l ~ U(-θ, θ), ω_l ~ U(-ω, ω), i_m = 0, d ~ U(0, d) and the coupling
    spring unloaded: the K_cs terms of rows 3 and 5 of eq. (40) cancel."""
    env = make_env(initial_state="random", init_kwargs={"theta": 2.0, "omega": 3.0, "d": 4.0}, N_cl=N_cl, N_cm=N_cm)
    A1c = pm.A1c(pm.params(N_cl=N_cl, N_cm=N_cm, K_l=0.0, b_m=0.0, b_l=0.0))
    seen = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        z = info["state"]
        assert z[0] == 0.0
        assert abs(z[3]) <= 2.0 and abs(z[4]) <= 3.0 and 0.0 <= z[5] <= 4.0
        x_no_current = np.concatenate([[0.0], z[1:5]])
        torque = A1c @ x_no_current  # spring-only accelerations (damping and K_l zeroed)
        assert abs(torque[2]) <= 1e-9 * np.abs(A1c[2]).max() * np.abs(z).max()
        assert abs(torque[4]) <= 1e-9 * np.abs(A1c[4]).max() * np.abs(z).max()
        seen.append(z)
    seen = np.array(seen)
    assert len(np.unique(seen[:, 3])) == 20  # really random
    assert seen[:, 3].min() < -0.5 and seen[:, 3].max() > 0.5


# --------------------------------------------------------------------------- seeding
def _episode(env, actions, seed=None, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = {"obs": [obs], "rew": [], "state": [info["state"]], "ref": env.unwrapped.reference_trajectory.copy()}
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out["obs"].append(obs)
        out["rew"].append(r)
        out["state"].append(info["state"])
        if te or tr:
            break
    return {k: np.array(v) for k, v in out.items()}


def _assert_same(e1, e2):
    for key in e1:
        np.testing.assert_array_equal(e1[key], e2[key], err_msg=key)


KW_RANDOM = {"initial_state": "random", "episode_steps": 40, "reference_kwargs": {"min_dwell": 0.05, "max_dwell": 0.2}}


def test_same_seed_same_episode(make_env):
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, size=(40, 1)).astype(np.float32)
    e1 = _episode(make_env(**KW_RANDOM), actions, seed=123)
    e2 = _episode(make_env(**KW_RANDOM), actions, seed=123)
    _assert_same(e1, e2)
    assert len(e1["rew"]) == 40


def test_different_seeds_different_references(make_env):
    env = make_env(**KW_RANDOM)
    refs = []
    for seed in range(6):
        env.reset(seed=seed)
        refs.append(env.unwrapped.reference_trajectory[:, 0].copy())
    for i in range(6):
        for j in range(i):
            assert not np.array_equal(refs[i], refs[j])


def test_unseeded_reset_continues_generator(make_env):
    actions = np.random.default_rng(1).uniform(-1, 1, size=(40, 1)).astype(np.float32)
    a, b = make_env(**KW_RANDOM), make_env(**KW_RANDOM)
    eps_a = [_episode(a, actions, seed=9)] + [_episode(a, actions) for _ in range(3)]
    # b is reset without seed in the middle of an episode too
    eps_b = [_episode(b, actions[:10], seed=9)] + [_episode(b, actions) for _ in range(3)]
    for ea, eb in zip(eps_a[1:], eps_b[1:]):
        _assert_same(ea, eb)
    # the episodes are different from one another: the generator moved on
    for i in range(4):
        for j in range(i):
            assert not np.array_equal(eps_a[i]["ref"], eps_a[j]["ref"])
            assert not np.array_equal(eps_a[i]["state"][0], eps_a[j]["state"][0])
    # re-seeding starts over
    _assert_same(_episode(a, actions, seed=9), eps_a[0])


@pytest.mark.parametrize("clone", ["pickle", "pickle-unwrapped", "deepcopy"])
@pytest.mark.parametrize("extra", [{}, {"R_tt": 0.2, "K_cs": 5e4, "thermal_model": "abs"}])
def test_clone_mid_episode_continues_identically(make_env, clone, extra):
    env = make_env(**KW_RANDOM, **extra)
    actions = np.random.default_rng(2).uniform(-1.3, 1.3, size=(40, 1)).astype(np.float32)
    env.reset(seed=5)
    for a in actions[:15]:
        env.step(a)
    if clone == "pickle":
        twin = pickle.loads(pickle.dumps(env))
    elif clone == "pickle-unwrapped":
        twin = pickle.loads(pickle.dumps(env.unwrapped))
    else:
        twin = copy.deepcopy(env)
    assert twin.unwrapped.model.params == env.unwrapped.model.params
    assert twin.unwrapped.model.thermal_model == env.unwrapped.model.thermal_model
    for a in actions[15:]:
        o1, r1, te1, tr1, i1 = env.step(a)
        o2, r2, te2, tr2, i2 = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        np.testing.assert_array_equal(i1["state"], i2["state"])
    assert tr1
    # the generator was copied too: the next unseeded episodes agree
    _assert_same(_episode(env, actions), _episode(twin, actions))


# --------------------------------------------------------------------------- termination
@pytest.mark.parametrize("thermal_model", ["linear", "abs"])
@pytest.mark.parametrize("threshold,action", [(0.01, 1.0), (0.3, 0.3)])
def test_winding_failure(make_env, thermal_model, threshold, action):
    env = make_env(failure_temperature=threshold, thermal_model=thermal_model, episode_steps=200)
    env.reset(seed=0)
    ds = []
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(np.array([action], dtype=np.float32))
        ds.append(info["state"][5])
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["termination_reason"] == "winding_failure"
    assert ds[-1] > threshold and all(d <= threshold for d in ds[:-1])
    assert np.all(np.abs(info["state"][:5]) <= env.unwrapped.config.envelope[:5])
    assert "terminal_cost" not in info
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, dtype=np.float32))


def test_negative_temperature_leaves_envelope(make_env):
    """Linear thermal model: a sustained negative current cools the winding below -failure_temperature,
    which is outside the envelope |d| <= failure_temperature."""
    env = make_env(failure_temperature=0.3, episode_steps=200)
    env.reset(seed=0)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(np.array([-1.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and info["termination_reason"] == "envelope"
    assert info["state"][5] < -0.3


def test_terminal_cost_not_added_on_termination(make_env):
    env = make_env(failure_temperature=0.01, terminal_cost=True)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.ones(1, dtype=np.float32))
    assert terminated and "terminal_cost" not in info and reward == -info["utility"]


# --------------------------------------------------------------------------- envelope
def _brute_gains():
    Ad, Bd = pm.zoh(pm.params())
    A1, b = Ad[:5, :5], Bd[:5, 0].copy()
    h = [b]
    for _ in range(20_000):
        b = A1 @ b
        h.append(b)
        if np.abs(b).max() < 1e-18:
            break
    h = np.array(h)  # h[j] = A1^j B1
    return h, np.abs(h).sum(axis=0)


def test_envelope_covers_l1_bound(make_env):
    env = make_env()
    _, gains = _brute_gains()
    np.testing.assert_allclose(env.unwrapped.model.impulse_l1_gains(), gains, rtol=1e-9)
    envelope = env.unwrapped.config.envelope
    assert np.all(envelope[:5] >= ACTION_LIMIT * gains)
    assert envelope[5] == 100.0  # default failure temperature


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"initial_state": "random"}, {"initial_state": "random", "init_kwargs": {"theta": 5.0, "omega": 20.0}}],
    ids=["rest", "random", "random-wide"],
)
def test_envelope_never_left_under_random_actions(make_env, kwargs):
    env = make_env(episode_steps=3000, **kwargs)
    envelope = env.unwrapped.config.envelope
    _, gains = _brute_gains()
    rng = np.random.default_rng(3)
    peak = np.zeros(6)
    for episode in range(3):
        _, info = env.reset(seed=episode)
        if episode % 2:
            actions = rng.choice([-1.0, 1.0], size=(3000, 1)).astype(np.float32)  # bang-bang
        else:
            actions = rng.uniform(-1.0, 1.0, size=(3000, 1)).astype(np.float32)
        states = [info["state"]]
        for a in actions:
            obs, _, terminated, truncated, info = env.step(a)
            assert not terminated, info.get("termination_reason")
            states.append(info["state"])
        assert truncated and env.observation_space.contains(obs)
        states = np.abs(np.array(states))
        peak = np.maximum(peak, states.max(axis=0))
        if not kwargs:  # from rest: |x_k| <= a · Σ_j |A1^j B1| (triangle inequality)
            assert np.all(states[:, :5] <= ACTION_LIMIT * gains * (1 + 1e-9))
    assert np.all(peak <= envelope)
    assert peak[3] > 1.0  # the runs did move the load


def test_worst_case_input_reaches_l1_bound_inside_envelope(make_env):
    """The bang-bang input u_k = a·sign(h_{K-1-k}) drives x_K[i] to a·Σ_j|h_j[i]|: the bound is tight,
    and the environment still does not terminate."""
    h, gains = _brute_gains()
    K = 2500  # |A1^K| ~ 0.9913^2500 ~ 3e-10: the tail is negligible
    env = make_env(episode_steps=K, reference="constant")
    envelope = env.unwrapped.config.envelope
    for i in range(5):
        signs = np.sign(h[:K, i])[::-1]
        env.reset(seed=0)
        for s in signs:
            _, _, terminated, _, info = env.step(np.array([s], dtype=np.float32))
            assert not terminated
        x = info["state"]
        assert abs(x[i]) >= ACTION_LIMIT * gains[i] * (1 - 1e-6)
        assert abs(x[i]) <= ACTION_LIMIT * gains[i] * (1 + 1e-9)
        assert abs(x[i]) <= envelope[i]
