"""docs/model.md §5: every invalid argument raises the documented error, and the message names the argument."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ema_env import EMAModel, EMAParameters
from ema_env.sb3 import EMADegradationSB3VecEnv

ENV_ID = "EMADegradation-v0"

BAD_KWARGS = [
    # (kwargs, error, regex naming the argument)
    ({"foo": 1}, TypeError, r"unknown keyword.*'foo'"),
    ({"Q_1": 1e8}, TypeError, r"'Q_1'"),
    ({"task": "fly"}, ValueError, r"task.*'fly'"),
    ({"reference": "triangle"}, ValueError, r"reference must be one of.*'triangle'"),
    ({"thermal_model": "cubic"}, ValueError, r"thermal_model.*'cubic'"),
    ({"Q": np.ones((2, 2))}, ValueError, r"Q must be.*shape"),
    ({"task": "regulate", "Q": np.eye(3)}, ValueError, r"Q must be.*5x5"),
    ({"Q": -1.0}, ValueError, r"Q must be positive semidefinite"),
    ({"Q": np.nan}, ValueError, r"Q must be finite"),
    ({"Q": np.inf}, ValueError, r"Q must be finite"),
    ({"task": "regulate", "Q": np.diag([1.0, 1.0, -1.0, 1.0, 1.0])}, ValueError, r"Q must be positive semidefinite"),
    ({"task": "regulate", "Q": np.triu(np.ones((5, 5)))}, ValueError, r"Q must be symmetric"),
    ({"Q": "big"}, ValueError, r"Q must be"),
    ({"R": 0.0}, ValueError, r"R must be positive definite"),
    ({"R": -1.0}, ValueError, r"R must be positive definite"),
    ({"R": np.nan}, ValueError, r"R must be finite"),
    ({"R": np.ones((2, 2))}, ValueError, r"R must be.*shape"),
    ({"Q1": -1.0}, ValueError, r"Q1 must be positive semidefinite"),
    ({"Q1": np.inf}, ValueError, r"Q1 must be finite"),
    ({"Q1": [1.0, 2.0]}, ValueError, r"Q1 must be.*shape"),
    ({"S_N": -1.0}, ValueError, r"S_N must be positive semidefinite"),
    ({"S_N": np.nan}, ValueError, r"S_N must be finite"),
    ({"S_N": np.ones((3, 3))}, ValueError, r"S_N must be.*shape"),
    ({"P_N": -1.0}, ValueError, r"P_N must be positive semidefinite"),
    ({"P_N": np.inf}, ValueError, r"P_N must be finite"),
    ({"P_N": np.ones(3)}, ValueError, r"P_N must be.*shape"),
    ({"dt": 0.0}, ValueError, r"dt must be"),
    ({"dt": -0.01}, ValueError, r"dt must be"),
    ({"dt": np.nan}, ValueError, r"dt must be"),
    ({"dt": "0.01"}, ValueError, r"dt must be"),
    ({"episode_steps": 0}, ValueError, r"episode_steps must be"),
    ({"episode_steps": -10}, ValueError, r"episode_steps must be"),
    ({"episode_steps": 10.5}, ValueError, r"episode_steps must be"),
    ({"episode_steps": 10.0}, ValueError, r"episode_steps must be"),
    ({"episode_steps": True}, ValueError, r"episode_steps must be"),
    ({"preview_steps": -1}, ValueError, r"preview_steps must be"),
    ({"preview_steps": 1.5}, ValueError, r"preview_steps must be"),
    ({"action_limit": 0.0}, ValueError, r"action_limit must be"),
    ({"action_limit": -5.0}, ValueError, r"action_limit must be"),
    ({"failure_temperature": 0.0}, ValueError, r"failure_temperature must be"),
    ({"failure_temperature": np.inf}, ValueError, r"failure_temperature must be"),
    ({"terminal_cost": "yes"}, ValueError, r"terminal_cost must be"),
    ({"observation_dtype": np.int32}, ValueError, r"observation_dtype must be"),
    ({"initial_state": "anywhere"}, ValueError, r"initial_state must be.*'anywhere'"),
    ({"init_kwargs": {"phi": 1.0}}, ValueError, r"init_kwargs.*'phi'"),
    ({"init_kwargs": {"theta": -1.0}}, ValueError, r"init_kwargs\['theta'\]"),
    ({"render_mode": "human"}, ValueError, r"render_mode"),
    ({"A2c": np.ones(3)}, ValueError, r"A2c must be"),
    ({"A2c": np.ones(5), "thermal_model": "abs"}, ValueError, r"A2c must be zero"),
    ({"params": {"R_tt": 0.1}}, ValueError, r"params must be an EMAParameters"),
    # reference arrays
    ({"reference": np.zeros(10), "episode_steps": 20}, ValueError, r"reference array is too short.*21"),
    ({"reference": np.full(21, np.nan), "episode_steps": 20}, ValueError, r"reference array must be finite"),
    ({"reference": np.r_[np.zeros(20), np.inf], "episode_steps": 20}, ValueError, r"reference array must be finite"),
    ({"reference": np.zeros((21, 2)), "episode_steps": 20}, ValueError, r"reference array must have shape"),
    ({"reference": np.zeros((3, 7, 1)), "episode_steps": 20}, ValueError, r"reference array must have shape"),
    ({"reference": np.full(21, 1e4), "episode_steps": 20}, ValueError, r"reference sample 0 .*envelope"),
    ({"reference": ["a"] * 21, "episode_steps": 20}, ValueError, r"reference (array )?must be one of .* or an array of numbers"),
    ({"reference": np.zeros(21), "reference_kwargs": {"value": 1.0}, "episode_steps": 20}, ValueError, r"reference_kwargs"),
    ({"task": "regulate", "reference": "sine"}, ValueError, r"reference is not used"),
    ({"task": "regulate", "reference_kwargs": {"value": 1.0}}, ValueError, r"reference_kwargs is not used"),
    # reference_kwargs
    ({"reference": "sine", "reference_kwargs": {"frequency": 1.0}}, ValueError, r"reference_kwargs.*'frequency'"),
    ({"reference": "constant", "reference_kwargs": {"amplitude": 1.0}}, ValueError, r"reference_kwargs.*'amplitude'"),
    ({"reference": "sine", "reference_kwargs": {"period": 0.0}}, ValueError, r"reference_kwargs\['period'\]"),
    ({"reference": "square", "reference_kwargs": {"period": -2.0}}, ValueError, r"reference_kwargs\['period'\]"),
    ({"reference": "random_steps", "reference_kwargs": {"low": 1.0, "high": 0.0}}, ValueError, r"'low'.*'high'"),
    (
        {"reference": "random_steps", "reference_kwargs": {"min_dwell": 5.0, "max_dwell": 2.0}},
        ValueError,
        r"'min_dwell'.*'max_dwell'",
    ),
    ({"reference": "random_steps", "reference_kwargs": {"min_dwell": 0.001}}, ValueError, r"min_dwell"),
    ({"reference": "step", "reference_kwargs": {"t_step": np.nan}}, ValueError, r"reference_kwargs\['t_step'\]"),
    ({"reference": "constant", "reference_kwargs": {"value": "1"}}, ValueError, r"reference_kwargs\['value'\]"),
    ({"reference": "sine", "reference_kwargs": [1.0]}, ValueError, r"reference_kwargs must be a dict"),
    # model parameters
    ({"J_m": -2e-3}, ValueError, r"J_m must be > 0"),
    ({"L_tt": 0.0}, ValueError, r"L_tt must be > 0"),
    ({"K_cs": np.nan}, ValueError, r"K_cs must be finite"),
    ({"b_l": -0.1}, ValueError, r"b_l must be >= 0"),
    ({"R0": -0.24}, ValueError, r"R0 must be >= 0"),
    ({"T0": np.inf}, ValueError, r"T0 must be finite"),
    ({"K_t": "1.01"}, ValueError, r"K_t must be a real number"),
]


_IDS = [repr(c[0])[:60] for c in BAD_KWARGS]


@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")  # Gymnasium's own note before ours
@pytest.mark.parametrize("kwargs,error,match", BAD_KWARGS, ids=_IDS)
def test_bad_constructor_kwargs(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make(ENV_ID, **kwargs)


@pytest.mark.parametrize("kwargs,error,match", BAD_KWARGS[:6] + BAD_KWARGS[-4:], ids=_IDS[:6] + _IDS[-4:])
def test_bad_kwargs_vector_and_sb3(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    with pytest.raises(error, match=match):
        EMADegradationSB3VecEnv(n_envs=2, **kwargs)


@pytest.mark.parametrize("name, kw", [
    ("constant", {"value": 1e4}),
    ("step", {"after": -200.0}),
    ("square", {"amplitude": 90.0, "offset": 20.0}),
    ("sine", {"amplitude": 150.0}),
    ("random_steps", {"low": -500.0}),
])
def test_named_reference_outside_envelope_raises_at_construction(name, kw):
    """The largest |r| a named generator can reach is known from its parameters."""
    with pytest.raises(ValueError, match=r"reference=.*envelope"):
        gym.make(ENV_ID, reference=name, reference_kwargs=kw)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"J_l": -1.0}, r"J_l must be > 0"),
        ({"J_m": 0.0}, r"J_m must be > 0"),
        ({"K_t": float("nan")}, r"K_t must be finite"),
        ({"R_tt": -0.1}, r"R_tt must be >= 0"),
        ({"N_cm": float("inf")}, r"N_cm must be finite"),
        ({"b_m": None}, r"b_m must be a real number"),
        ({"K_e": True}, r"K_e must be a real number"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EMAParameters(**kwargs)


def test_unknown_parameter_name():
    with pytest.raises(TypeError, match="foo"):
        EMAParameters(foo=1.0)
    with pytest.raises(TypeError, match="foo"):
        EMAParameters().replace(foo=1.0)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"dt": 0.0}, "dt must be"),
        ({"thermal_model": "quadratic"}, "thermal_model"),
        ({"abs_panels": 0, "thermal_model": "abs"}, "abs_panels"),
        ({"abs_nodes": 2.5, "thermal_model": "abs"}, "abs_nodes"),
        ({"A2c": np.full(5, np.nan)}, "A2c"),
        ({"params": "paper"}, "params"),
    ],
)
def test_bad_model_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EMAModel(**kwargs)


# --------------------------------------------------------------------------- step / reset
def test_step_before_reset():
    env = gym.make(ENV_ID)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(1, dtype=np.float32))
    # through gym.make, Gymnasium's OrderEnforcing wrapper answers first
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(1, dtype=np.float32))


def test_step_after_episode_end():
    env = gym.make(ENV_ID, episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(1, dtype=np.float32))
    with pytest.raises(RuntimeError, match="episode has ended.*reset"):
        env.step(np.zeros(1, dtype=np.float32))
    env.reset()
    env.step(np.zeros(1, dtype=np.float32))  # fine again


@pytest.mark.parametrize(
    "action,match",
    [
        (np.array([np.nan], dtype=np.float32), "action must be finite"),
        (np.array([np.inf]), "action must be finite"),
        (np.array([-np.inf]), "action must be finite"),
        (np.zeros(2, dtype=np.float32), r"action must have shape \(1,\)"),
        (np.zeros((1, 1), dtype=np.float32), r"action must have shape \(1,\)"),
        (np.zeros(0), r"action must have shape \(1,\)"),
        ("left", "action must be"),
        (None, "action must be"),
    ],
)
def test_bad_actions(action, match):
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0, options={"x0": [1.0, 0.0, 0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(action)
    # nothing happened: the state did not move and the episode goes on
    np.testing.assert_array_equal(env.unwrapped.state, info["state"])
    assert env.unwrapped.elapsed_steps == 0
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["step"] == 1


@pytest.mark.parametrize(
    "options,match",
    [
        ({"x_0": [0.0] * 5}, r"reset options.*'x_0'"),
        ({"x0": [0.0] * 4}, r"options\['x0'\]"),
        ({"x0": np.zeros((5, 1))}, r"options\['x0'\]"),
        ({"x0": [np.nan, 0, 0, 0, 0]}, r"options\['x0'\]"),
        ({"d0": np.nan}, r"options\['d0'\]"),
        ({"d0": np.inf}, r"options\['d0'\]"),
        ({"d0": [1.0, 2.0]}, r"options\['d0'\]"),
        ({"x0": [1e5, 0, 0, 0, 0]}, r"initial state component 0 .*envelope"),
        ({"x0": [0, 0, 0, 500.0, 0]}, r"initial state component 3 .*envelope"),
        ({"d0": 1e5}, r"initial state component 5 .*envelope"),
        ({"initial_state": "somewhere"}, r"options\['initial_state'\]"),
        ("x0", r"options must be a dict"),
    ],
)
def test_bad_reset_options(options, match):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("seed", [-1, 1.5, "0"])
def test_bad_seed_single(seed):
    env = gym.make(ENV_ID)
    # Gymnasium's Env.reset validates the seed (gymnasium.error.Error naming it)
    with pytest.raises(gym.error.Error, match="(?i)seed"):
        env.reset(seed=seed)


# --------------------------------------------------------------------------- vector / SB3
def _vec(**kwargs):
    return gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)


@pytest.mark.parametrize(
    "actions,match",
    [
        (np.zeros((2, 1), dtype=np.float32), r"actions must have shape \(3, 1\)"),
        (np.zeros((3, 2), dtype=np.float32), r"actions must have shape \(3, 1\)"),
        (np.zeros((1, 3), dtype=np.float32), r"actions must have shape \(3, 1\)"),
        (np.zeros(4), r"actions must have shape \(3, 1\)"),
        (np.array([[0.0], [np.nan], [0.0]]), r"actions must be finite.*\[1\]"),
        (np.array([[np.inf], [0.0], [-np.inf]]), r"actions must be finite.*\[0, 2\]"),
        ("go", r"actions must be"),
    ],
)
def test_bad_vector_actions(actions, match):
    vec = _vec()
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        vec.step(actions)
    sb3 = EMADegradationSB3VecEnv(n_envs=3, seed=0)
    sb3.reset()
    with pytest.raises(ValueError, match=match):
        sb3.step(actions)


def test_vector_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        _vec().step(np.zeros((3, 1), dtype=np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        EMADegradationSB3VecEnv(n_envs=3).step(np.zeros((3, 1), dtype=np.float32))


@pytest.mark.parametrize(
    "seed,error,match",
    [
        (-1, ValueError, r"seed must be an integer >= 0"),
        ([1, 2], ValueError, r"seed must be None, an int or a list of 3"),
        ("0", ValueError, r"seed must be"),
        (1.5, ValueError, r"seed must be"),
        ([1, -2, 3], ValueError, r"seed\[1\] must be an integer >= 0"),
    ],
)
def test_bad_vector_seeds(seed, error, match):
    with pytest.raises(error, match=match):
        _vec().reset(seed=seed)


@pytest.mark.parametrize("seed", [-1, 1.5])
def test_bad_sb3_seeds(seed):
    venv = EMADegradationSB3VecEnv(n_envs=2, seed=seed)
    with pytest.raises(gym.error.Error, match="(?i)seed"):
        venv.reset()


@pytest.mark.parametrize(
    "options,match",
    [
        ({"reset_mask": np.ones(2, dtype=bool)}, r"options\['reset_mask'\]"),
        ({"reset_mask": np.ones(3, dtype=int)}, r"options\['reset_mask'\]"),
        ({"reset_mask": np.ones(3, dtype=bool), "x1": 0.0}, r"reset options.*'x1'"),
        ({"x0": [0.0]}, r"options\['x0'\]"),
    ],
)
def test_bad_vector_reset_options(options, match):
    with pytest.raises(ValueError, match=match):
        _vec(autoreset_mode="disabled").reset(seed=0, options=options)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"num_envs": 0}, "num_envs must be"),
        ({"num_envs": 2.0}, "num_envs must be"),
        ({"num_envs": 2, "autoreset_mode": "sometimes"}, "autoreset_mode must be"),
    ],
)
def test_bad_vector_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **kwargs)


def test_bad_sb3_construction():
    with pytest.raises(ValueError, match="num_envs must be"):
        EMADegradationSB3VecEnv(n_envs=0)
    venv = EMADegradationSB3VecEnv(n_envs=2)
    with pytest.raises(AttributeError, match="'nonexistent'"):
        venv.get_attr("nonexistent")
    with pytest.raises(AttributeError, match="'model'"):
        venv.set_attr("model", None)


# ------------------------------------------------------------------ sizes, overflow, small dt
@pytest.mark.parametrize("kwargs, match", [
    ({"preview_steps": 10**9}, r"preview_steps=1000000000 needs .*GiB"),
    ({"episode_steps": 10**9}, r"episode_steps=1000000000 needs .*GiB"),
    ({"dt": 1e6}, r"dt = 1000000.0 s: .*overflows.*smaller dt"),
    ({"L_tt": 1e-300}, r"L_tt=1e-300"),
    ({"K_cs": 1e300}, r"K_cs=1e\+300"),
    ({"K_cs": 0.0, "K_l": 0.0}, r"not Schur stable.*K_cs=0.0, K_l=0.0"),
])
def test_sizes_and_overflowing_models_are_refused_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        gym.make(ENV_ID, **kwargs)
    assert "state_bounds" not in str(err.value)


def test_vector_env_size_limit_names_num_envs():
    with pytest.raises(ValueError, match=r"num_envs=100000000 needs"):
        gym.make_vec(ENV_ID, num_envs=10**8, vectorization_mode="vector_entry_point")


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("dt", [1e-5, 1e-6])
def test_small_dt_envelope_bounds_the_continuous_impulse_response(dt):
    """For small dt, Σ_k |A1^k B1| tends to ∫_0^∞ |e^{A1c t} B1c| dt (a Riemann sum): the gains
    must be at least that integral (scipy quadrature of the modal form of e^{A1c t} B1c) and close
    to it, and at least the DC gain |A1c⁻¹ B1c| (a constant input's steady state)."""
    import scipy.integrate

    m = EMAModel(dt=dt)
    gains = m.impulse_l1_gains()
    A, b = m.A1c, m.B1c[:, 0]
    lam, V = np.linalg.eig(A)
    c = np.linalg.solve(V, b)
    dc = np.abs(np.linalg.solve(A, b))
    for i in (0, 3):
        def g(t, i=i):
            return abs(float(np.real(V[i] @ (np.exp(lam * t) * c))))

        integral = sum(scipy.integrate.quad(g, a, b_, limit=4000)[0]
                       for a, b_ in zip(np.r_[0, np.geomspace(1e-4, 60, 40)][:-1], np.geomspace(1e-4, 60, 40)))
        assert gains[i] >= dc[i] * (1 - 1e-9)
        assert gains[i] == pytest.approx(integral, rel=2e-2)


def test_constant_full_action_at_small_dt_is_not_terminated():
    env = gym.make(ENV_ID, dt=1e-6, episode_steps=20_000, reference="constant")
    env.reset(seed=0)
    for _ in range(20_000):
        _, _, terminated, truncated, info = env.step(np.ones(1, dtype=np.float32))
        assert not terminated, info
    assert truncated


@pytest.mark.parametrize("action", ["0.5", b"0.5", np.array([0.5 + 0.1j]), np.array([True]), 1j, np.array(["1"])])
def test_non_numeric_actions_are_refused(action):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be a real number"):
        env.unwrapped.step(action)
    vec = gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be a real array"):
        vec.step(np.array([[action]]) if not isinstance(action, (str, bytes)) else action)


def test_numpy_float32_parameters_are_accepted_as_numbers():
    p = EMAParameters(R_tt=np.float32(0.2), K_t=np.float64(1.0), b_l=np.int64(0))
    assert p.R_tt == pytest.approx(0.2) and type(p.R_tt) is float and p.b_l == 0.0
    gym.make(ENV_ID, R_tt=np.float32(0.2), dt=np.float32(0.01))


def test_bad_vector_seed_list_resets_no_sub_environment():
    vec = _vec()
    vec.reset(seed=[5, 6, 7])
    before = vec.unwrapped.states.copy()
    vec.step(np.full((3, 1), 0.3, dtype=np.float32))
    mid = vec.unwrapped.states.copy()
    with pytest.raises(ValueError, match=r"seed\[2\]"):
        vec.reset(seed=[1, 2, -1])
    np.testing.assert_array_equal(vec.unwrapped.states, mid)
    assert not np.array_equal(mid, before)


def test_solve_dare_refuses_complex_input():
    from controllers import solve_dare

    with pytest.raises(ValueError, match="A must be a real matrix"):
        solve_dare(1j * np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1))
