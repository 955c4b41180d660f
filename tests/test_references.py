"""Reference generators against their formulas, computed here sample by sample."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ENV_ID = "EMADegradation-v0"
DT = 0.01


def _reference(reference, kwargs=None, N=200, seed=0, **env_kwargs):
    env = gym.make(ENV_ID, reference=reference, reference_kwargs=kwargs, episode_steps=N, **env_kwargs)
    env.reset(seed=seed)
    ref = env.unwrapped.reference_trajectory
    assert ref.shape == (N + 1, 1) and ref.dtype == np.float64
    return ref[:, 0]


def _segments(r):
    """Lengths and levels of the constant runs of ``r``."""
    change = np.flatnonzero(np.diff(r) != 0) + 1
    bounds = np.concatenate([[0], change, [r.size]])
    return np.diff(bounds), r[bounds[:-1]]


# --------------------------------------------------------------------------- deterministic generators
def test_constant():
    np.testing.assert_array_equal(_reference("constant"), np.ones(201))  # default value 1 rad
    np.testing.assert_array_equal(_reference("constant", {"value": -0.7}), np.full(201, -0.7))


@pytest.mark.parametrize(
    "kwargs,first_after",
    [
        ({}, 100),  # defaults: 0 -> 1 rad at t_step = 1 s
        ({"before": 0.5, "after": -2.0, "t_step": 0.25}, 25),  # t = 0.25 s is sample 25
        ({"before": 0.5, "after": -2.0, "t_step": 0.253}, 26),  # first sample at or after 0.253 s
        ({"t_step": 0.0}, 0),
        ({"t_step": 5.0}, 201),  # after the episode
    ],
)
def test_step(kwargs, first_after):
    before, after = kwargs.get("before", 0.0), kwargs.get("after", 1.0)
    expected = np.array([before if k < first_after else after for k in range(201)])
    np.testing.assert_array_equal(_reference("step", kwargs), expected)


@pytest.mark.parametrize("period,amplitude,offset", [(10.0, 1.0, 0.0), (0.2, 0.5, 0.1), (1.0, 2.0, -1.0)])
def test_square_starts_high_and_flips_every_half_period(period, amplitude, offset):
    N = 1200
    half = round(period / 2 / DT)  # samples per half period
    kwargs = {"period": period, "amplitude": amplitude, "offset": offset}
    if period == 10.0:
        kwargs = {}  # the defaults: amplitude 1, period 10 s, offset 0
    expected = np.array([offset + (amplitude if (k // half) % 2 == 0 else -amplitude) for k in range(N + 1)])
    np.testing.assert_array_equal(_reference("square", kwargs, N=N), expected)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(half=st.integers(1, 40), amplitude=st.floats(0.0, 3.0), offset=st.floats(-1.0, 1.0))
def test_square_random_periods(half, amplitude, offset):
    N = 300
    r = _reference("square", {"period": 2 * half * DT, "amplitude": amplitude, "offset": offset}, N=N)
    expected = np.array([offset + (amplitude if (k // half) % 2 == 0 else -amplitude) for k in range(N + 1)])
    np.testing.assert_array_equal(r, expected)


@pytest.mark.parametrize(
    "kwargs", [{}, {"amplitude": 0.3, "period": 0.37, "phase": 1.1, "offset": -0.2}, {"period": 2.0, "phase": -3.0}]
)
def test_sine(kwargs):
    A, P = kwargs.get("amplitude", 1.0), kwargs.get("period", 10.0)
    ph, o = kwargs.get("phase", 0.0), kwargs.get("offset", 0.0)
    expected = [o + A * math.sin(2 * math.pi * k * DT / P + ph) for k in range(501)]
    np.testing.assert_allclose(_reference("sine", kwargs, N=500), expected, rtol=1e-12, atol=1e-12)


def test_named_reference_runs_on_into_the_preview():
    N, H = 50, 6
    kwargs = {"amplitude": 0.4, "period": 0.3}
    env = gym.make(ENV_ID, reference="sine", reference_kwargs=kwargs, episode_steps=N, preview_steps=H,
                   observation_dtype=np.float64)
    env.reset(seed=0)
    for _ in range(N):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    expected = [0.4 * math.sin(2 * math.pi * k * DT / 0.3) for k in range(N, N + H + 1)]
    np.testing.assert_allclose(obs[6:], expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- random steps
@pytest.mark.parametrize(
    "kwargs",
    [
        {"low": -0.5, "high": 2.0, "min_dwell": 0.05, "max_dwell": 0.12},
        {"low": 0.1, "high": 0.3, "min_dwell": 0.01, "max_dwell": 0.04},
        {"low": -1.0, "high": 1.0, "min_dwell": 0.07, "max_dwell": 0.07},
    ],
)
def test_random_steps_levels_and_dwells(kwargs):
    N = 1500
    lo, hi = round(kwargs["min_dwell"] / DT), round(kwargs["max_dwell"] / DT)
    all_lengths, all_levels = [], []
    for seed in range(3):
        r = _reference("random_steps", kwargs, N=N, seed=seed)
        lengths, levels = _segments(r)
        assert np.all(levels >= kwargs["low"]) and np.all(levels <= kwargs["high"])
        assert np.all(lengths[:-1] >= lo) and np.all(lengths[:-1] <= hi)
        assert 1 <= lengths[-1] <= hi  # the last segment is cut by the episode end
        all_lengths.extend(lengths[:-1])
        all_levels.extend(levels)
    all_lengths, all_levels = np.array(all_lengths), np.array(all_levels)
    # the dwell is drawn over the whole integer range, the level over the whole interval
    assert all_lengths.min() == lo and all_lengths.max() == hi
    span = kwargs["high"] - kwargs["low"]
    assert all_levels.min() < kwargs["low"] + 0.1 * span and all_levels.max() > kwargs["high"] - 0.1 * span


def test_random_steps_defaults():
    """Defaults: levels in [-1, 1], dwell 2 s to 8 s (200 to 800 samples)."""
    r = _reference("random_steps", None, N=6000, seed=1)
    np.testing.assert_array_equal(_reference(None, None, N=6000, seed=1), r)  # the default reference
    lengths, levels = _segments(r)
    assert np.all(np.abs(levels) <= 1.0)
    assert np.all(lengths[:-1] >= 200) and np.all(lengths[:-1] <= 800) and lengths[-1] <= 800
    assert len(lengths) >= 8


def test_random_steps_reproducible_from_seed():
    kw = {"min_dwell": 0.02, "max_dwell": 0.1}
    a = _reference("random_steps", kw, seed=11)
    np.testing.assert_array_equal(_reference("random_steps", kw, seed=11), a)
    assert not np.array_equal(_reference("random_steps", kw, seed=12), a)


def test_random_steps_preview_continues_the_segments():
    N, H = 100, 30
    kw = {"min_dwell": 0.05, "max_dwell": 0.08}
    env = gym.make(ENV_ID, reference="random_steps", reference_kwargs=kw, episode_steps=N, preview_steps=H,
                   observation_dtype=np.float64)
    env.reset(seed=3)
    head = env.unwrapped.reference_trajectory[:, 0]
    for _ in range(N):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    np.testing.assert_array_equal(obs[6], head[-1])
    full = np.concatenate([head, obs[7:]])
    lengths, _ = _segments(full)
    assert np.all(lengths[:-1] >= 5) and np.all(lengths[:-1] <= 8)


# --------------------------------------------------------------------------- user arrays
def test_user_array_used_as_given():
    N = 40
    rng = np.random.default_rng(0)
    a = rng.uniform(-2, 2, size=N + 10)
    given_copy = a.copy()
    env = gym.make(ENV_ID, reference=a, episode_steps=N)
    a[:] = 99.0  # the env took a copy
    env.reset(seed=0)
    np.testing.assert_array_equal(env.unwrapped.reference_trajectory[:, 0], given_copy[: N + 1])
    seen = []
    for _ in range(N):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        seen.append(info["reference"])
    np.testing.assert_array_equal(seen, given_copy[:N])
    # (L, 1) columns are accepted too, and seeds do not change a user array
    env2 = gym.make(ENV_ID, reference=given_copy[: N + 1, None], episode_steps=N)
    env2.reset(seed=5)
    np.testing.assert_array_equal(env2.unwrapped.reference_trajectory[:, 0], given_copy[: N + 1])


@pytest.mark.parametrize("extra", [0, 2])
def test_user_array_held_at_last_value_in_preview(extra):
    N, H = 20, 5
    a = np.linspace(-1.0, 1.0, N + 1 + extra)
    env = gym.make(ENV_ID, reference=list(a), episode_steps=N, preview_steps=H, observation_dtype=np.float64)
    obs, _ = env.reset(seed=0)
    padded = np.concatenate([a, np.full(H + 1, a[-1])])
    np.testing.assert_array_equal(obs[6:], padded[: H + 1])
    for k in range(1, N + 1):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
        np.testing.assert_array_equal(obs[6:], padded[k : k + H + 1])
    np.testing.assert_array_equal(obs[6 + 1 + extra :], np.full(H - extra, a[-1]))
