"""Inputs whose results would be meaningless numbers (or no results at all) are refused up front,
naming the argument and its accepted range; a result that is undefined is reported as such.

- weights above ``MAX_WEIGHT`` (1e12): the cost's arithmetic loses the tracking part (``Q1=1e40``
  gave ``tracking_input = 0.0``, ``Q1=1e308`` a reward of −inf);
- noise larger than what it disturbs (``process_noise=1e300`` gave an RMSE of inf);
- strings where numbers belong (``Q1="1e8"`` was accepted while ``dt="0.01"`` was refused);
- a tiny ``dt`` no longer asks for 43 GiB at ``reset``;
- a zero optimum (a zero reference from rest on ``"abs"``) is ``J* = 0``, never −1e-9, and
  ``J / J*`` is undefined with the reason.
"""

from __future__ import annotations

import json
import math
import re

import gymnasium as gym
import numpy as np
import pytest
from cli_checks import assert_user_error, cli

from ema_env.config import make_config
from ema_env.references import check_reference_kwargs, generate_reference
from ema_env.sb3 import make_sb3_vec_env
from ema_env.validate import MAX_WEIGHT
from train.evaluation.metrics import ratio, undefined_ratio
from train.evaluation.optimum import certified_optimum, episode_start
from train.evaluation.results import fmt

ENV_ID = "EMADegradation-v0"


# ------------------------------------------------------------------ weights
@pytest.mark.parametrize("key", ["Q", "R", "Q1", "S_N", "P_N"])
@pytest.mark.parametrize("value", [1e13, 1e40, 1e308])
def test_weights_above_the_bound_are_refused(key, value):
    with pytest.raises(ValueError, match=rf"^{key} must have entries of at most 1e\+12"):
        make_config(**{key: value})


def test_the_bound_itself_is_accepted_and_its_reward_finite():
    env = gym.make(ENV_ID, Q1=MAX_WEIGHT, episode_steps=20, initial_state="random")
    env.reset(seed=0)
    for _ in range(20):
        _, reward, *_ = env.step(np.ones(1, dtype=np.float32))
        assert math.isfinite(reward)


def test_a_q1_range_above_the_bound_is_refused():
    with pytest.raises(ValueError, match=r"q1_range must lie within \[1e-30, 1e\+12\]"):
        make_config(q1_range=(1e2, 1e13))
    make_config(q1_range=(1e2, 1e12))


@pytest.mark.parametrize("key, value", [("Q1", "1e8"), ("Q", "4000"), ("R", "1"), ("S_N", ["1"]), ("P_N", b"1"),
                                        ("Q1", ["1e8"])])
def test_strings_are_refused_for_weights(key, value):
    with pytest.raises(ValueError, match=rf"^{key} must be a number .*got (the )?strings?"):
        make_config(**{key: value})


@pytest.mark.parametrize("options, key", [({"d0": "5"}, "options['d0']"), ({"x0": ["0"] * 5}, "options['x0']")])
def test_strings_are_refused_for_reset_options(options, key):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=rf"^{re.escape(key)} must be .*string"):
        env.reset(seed=0, options=options)


def test_a2c_as_a_string_names_a2c():
    with pytest.raises(ValueError, match=r"^A2c must be a finite array of shape \(5,\) or \(5, 1\), got the string"):
        make_config(A2c="x")
    with pytest.raises(ValueError, match=r"^A2c must be real"):
        make_config(A2c=np.ones(5) * 1j)


def test_a_seed_that_is_not_a_number_names_seed():
    with pytest.raises(ValueError, match=r"^seed must be an integer >= 0 or None, got 'x'"):
        make_sb3_vec_env(seed="x")


# ------------------------------------------------------------------ noise
@pytest.mark.parametrize("kwargs, match", [
    ({"process_noise": 1e300}, r"process_noise must be in \[0, action_limit = 50\] rad, got 1e\+300"),
    ({"process_noise": 10.5, "action_limit": 10.0}, r"process_noise must be in \[0, action_limit = 10\] rad"),
    ({"temperature_noise": 1e300}, r"temperature_noise must be in \[0, failure_temperature = 100\] K"),
    ({"observation": "output", "sensor_noise": {"d": 1e300}}, r"sensor_noise\['d'\] must be in \[0, 100\]"),
])
def test_noise_beyond_the_range_it_disturbs_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)


def test_noise_at_its_bound_keeps_the_episode_finite():
    env = gym.make(ENV_ID, process_noise=50.0, episode_steps=50)
    env.reset(seed=0)
    for _ in range(50):
        obs, reward, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert math.isfinite(reward) and np.all(np.isfinite(obs))
        if terminated or truncated:
            break


# ------------------------------------------------------------------ sizes
def test_a_tiny_dt_resets_without_a_huge_allocation():
    """dt = 1e-9: a dwell of 2–8 s is 2e9–8e9 samples; the 3001 samples of the episode are one level."""
    env = gym.make(ENV_ID, dt=1e-9)
    env.reset(seed=0)
    r = np.ravel(env.unwrapped.reference_trajectory)
    assert r.shape == (3001,) and np.all(r == r[0]) and -1.0 <= r[0] <= 1.0


@pytest.mark.parametrize("dt", [0.01, 0.002])
def test_random_steps_are_the_repeated_levels_of_their_draws(dt):
    """The same samples as repeating each drawn level for its drawn dwell (the generator's definition)."""
    kw = check_reference_kwargs("random_steps", {"min_dwell": 0.05, "max_dwell": 0.3}, dt)
    n = 2000
    got = generate_reference("random_steps", n, dt, np.random.default_rng(7), kw)
    rng = np.random.default_rng(7)
    lo, hi = round(0.05 / dt), round(0.3 / dt)
    dwell = rng.integers(lo, hi + 1, size=n // lo + 1)
    levels = rng.uniform(-1.0, 1.0, size=n // lo + 1)
    np.testing.assert_array_equal(got, np.repeat(levels, dwell)[:n])


# ------------------------------------------------------------------ undefined results
ZERO = dict(thermal_model="abs", reference="constant", reference_kwargs={"value": 0.0}, episode_steps=100,
            initial_state="rest")


def test_a_zero_optimum_is_zero_not_negative():
    """From rest with r = 0 doing nothing costs exactly 0, and no cost is below 0 (every term is a
    PSD quadratic form): the certified J* is 0, certified."""
    cfg = make_config(**ZERO)
    opt = certified_optimum(cfg, *episode_start(cfg, 0))
    assert opt.J_star == 0.0 and math.copysign(1.0, opt.J_star) == 1.0
    assert opt.reason == "" and opt.gap <= 1e-12


def test_ratios_to_a_zero_optimum_are_undefined_with_the_reason():
    assert ratio(0.0, 0.0) is None and ratio(1.0, 0.0) is None and ratio(1.0, -0.0) is None
    assert ratio(0.0, -9.5e-10) is None  # the certificate's round-off of a zero optimum
    assert ratio(2.0, 4.0) == 0.5
    assert ratio(float("inf"), 4.0) is None
    assert "J* = 0" in undefined_ratio(3.0, 0.0) and undefined_ratio(3.0, 4.0) == ""


def test_non_finite_numbers_are_never_printed_as_results():
    assert fmt(float("inf")) == "undefined" and fmt(float("nan")) == "undefined" and fmt(-float("inf")) == "undefined"
    assert fmt(1.5) == "1.5"


def test_evaluate_reports_the_undefined_ratio_of_a_zero_optimum(tmp_path, capsys):
    out = tmp_path / "o"
    kw = ["thermal_model:abs", "reference:constant", "reference_kwargs:{'value':0.0}", "initial_state:rest"]
    code, stdout, err = cli(["evaluate", "--suite", "fig2", "--horizon", "50", "--policy", "exact", "zero",
                             "--env-kwargs", *kw, "--no-progress", "--no-cache", "-o", str(out)], capsys)
    assert code == 0, err
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert rows and all(r["J_star"] == 0.0 and r["J_ratio"] is None for r in rows), rows
    assert "J / J* undefined" in stdout and "J* = 0" in stdout


# ------------------------------------------------------------------ at the command line
@pytest.mark.parametrize("kv, needles", [
    ("process_noise:1e300", ["--env-kwargs", "process_noise", "[0, action_limit = 50]"]),
    ("Q1:1e308", ["--env-kwargs", "Q1", "1e+12"]),
    ("Q1:'1e8'", ["--env-kwargs", "Q1", "string"]),
    ("R:'1'", ["--env-kwargs", "R", "string"]),
])
def test_the_cli_refuses_out_of_range_env_kwargs_before_any_work(tmp_path, capsys, kv, needles):
    out = tmp_path / "o"
    code, _, err = cli(["evaluate", "--suite", "fig2", "--horizon", "5", "--policy", "exact", "--env-kwargs", kv,
                        "--no-progress", "-o", str(out)], capsys)
    assert_user_error(code, err, *needles)
    assert not out.exists()
