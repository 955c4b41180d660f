"""Acting logic and run configurations written once: the certainty-equivalent Kalman loop
(:class:`controllers.observation.KalmanLoop`) against the filter stepped by hand, a residual
agent's settings parsed by one constructor, and a run's configurations built once and passed down
to :func:`train.evaluation.evaluate`."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import train.evaluation.protocol as protocol
from controllers.estimation import initial_state_prior, kalman_filter_for
from controllers.observation import KalmanLoop
from ema_env.config import make_config
from train.evaluation import Scenario, evaluate, make_policies
from train.evaluation.protocol import check_inputs
from train.rl.residual import ResidualSettings

OUTPUT = dict(observation="output", episode_steps=40, initial_state="random", process_noise=0.02,
              reference="sine", reference_kwargs={"period": 2.0}, preview_steps=3)


def test_kalman_loop_is_update_feedback_then_the_applied_input():
    """Per step: ẑ_{k|k} from y (the first p entries), the feedback on [ẑ, rest], the time update
    with clip(a, −1, 1) · action_limit (a returned unclipped); the filter here is stepped by hand
    with the same inputs, and the loop's recorded estimates are those updates."""
    config = make_config(**OUTPUT)
    p, limit = len(config.sensors), config.action_limit
    loop = KalmanLoop.for_config(config, record=True)
    by_hand = kalman_filter_for(config)
    mean, _ = initial_state_prior(config)
    rng = np.random.default_rng(3)
    rows = 2
    gain = rng.standard_normal(6 + config.preview_steps + 1)
    loop.start(rows)
    by_hand.reset(mean, n_rows=rows)
    expected = []
    seen: list[np.ndarray] = []

    def feedback(state: np.ndarray) -> np.ndarray:
        seen.append(state.copy())
        return 40.0 * state @ gain  # often far beyond [-1, 1]: the applied input is clipped

    for _ in range(25):
        obs = rng.standard_normal((rows, p + config.preview_steps + 1))
        a = loop.act(obs, feedback)
        zhat = by_hand.update(obs[:, :p])
        expected.append(zhat)
        np.testing.assert_array_equal(seen[-1], np.concatenate([zhat, obs[:, p:]], axis=1))
        np.testing.assert_array_equal(a, 40.0 * seen[-1] @ gain)
        by_hand.predict(np.clip(a, -1.0, 1.0) * limit)
        np.testing.assert_array_equal(loop.estimator.estimate, by_hand.estimate)
    assert np.abs(a).max() > 1.0  # the clip was exercised
    np.testing.assert_array_equal(loop.estimates(), np.stack(expected))
    loop.start(rows)  # a new episode: the prior again, nothing recorded
    assert loop.estimates().shape == (0, rows, 6)
    np.testing.assert_array_equal(loop.estimator.estimate, np.tile(mean, (rows, 1)))


def test_kalman_loop_refuses_what_is_not_an_estimator():
    with pytest.raises(ValueError, match="reset/update/predict"):
        KalmanLoop(object())


def test_residual_settings_are_parsed_and_validated_by_one_constructor():
    assert ResidualSettings.from_hyperparams({}) == ResidualSettings("causal", 0.2, None)
    got = ResidualSettings.from_hyperparams({"base": "classical", "residual_scale": 1, "base_preview_steps": 4}, 6)
    assert got == ResidualSettings("classical", 1.0, 4) and isinstance(got.scale, float)
    for hp, key in [({"base": "mpc"}, "base must be one of"), ({"residual_scale": 0}, "residual_scale must be"),
                    ({"residual_scale": True}, "residual_scale must be"),
                    ({"base_preview_steps": -1}, "base_preview_steps"),
                    ({"base_preview_steps": 7}, r"base_preview_steps \(7\) must be <= env_kwargs preview_steps \(6\)")]:
        with pytest.raises(ValueError, match=key):
            ResidualSettings.from_hyperparams(hp, 6)
    assert ResidualSettings.from_hyperparams({"base_preview_steps": 7}).base_preview_steps == 7  # no env: not checked


class _ZeroRows:
    rows = 1
    needs_env_observation = False
    full_information = False

    def start(self, references: Any) -> None:
        pass

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return np.zeros(1)


class _Agent:
    """A stand-in for a loaded agent: an interface of its own, u = 0."""

    def __init__(self, name: str, env_kwargs: dict[str, Any]) -> None:
        self.name = name
        self.env_kwargs = env_kwargs
        self.checked: list[Any] = []

    def check_env(self, env: Any) -> None:
        self.checked.append(env)

    def rows(self, config: Any, n: int) -> _ZeroRows:
        return _ZeroRows()


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    calls: list[dict[str, Any]] = []
    real = protocol.make_config

    def counted(**kwargs: Any) -> Any:
        calls.append(kwargs)
        return real(**kwargs)

    monkeypatch.setattr(protocol, "make_config", counted)
    return calls


def test_a_run_builds_each_distinct_configuration_once_and_evaluate_reuses_them(monkeypatch):
    """Three scenarios, two agents with the same interface and a Q1-conditioned one: 3 scenario
    configurations, 3 shared by the two agents, 3 of the conditioned agent (its q1_range from the
    scenario's configuration), and none rebuilt by evaluate given them."""
    base = dict(episode_steps=30, reference="sine", reference_kwargs={"period": 2.0})
    scen = [Scenario(f"s{q:g}", "g", {**base, "Q1": q}, 1) for q in (1e2, 1e6, 1e8)]
    a, b = _Agent("a", {"preview_steps": 5}), _Agent("b", {"preview_steps": 5})
    q = _Agent("q", {"preview_steps": 5, "q1_range": (1e2, 1e10)})
    policies = make_policies(["zero"], [a, b, q])
    calls = _counting(monkeypatch)
    run = check_inputs(scen, policies)
    assert len(calls) == 9
    assert [c["q1_range"] for c in calls if "q1_range" in c] == [(1e2, 1e2), (1e6, 1e6), (1e8, 1e8)]
    assert all(run.agents["a", s.name] is run.agents["b", s.name] for s in scen)
    assert [run.agents["a", s.name].preview_steps for s in scen] == [5] * 3
    calls.clear()
    res = evaluate(scen, policies, optimum=False, configs=run)
    assert calls == []
    assert {(r["policy"], r["scenario"]) for r in res["rows"] if r["available"]} == {
        (p.name, s.name) for p in policies for s in scen}
    # the same numbers as the configurations evaluate builds itself
    again = evaluate(scen, policies, optimum=False)
    assert [r["J"] for r in again["rows"]] == [r["J"] for r in res["rows"]]


def test_configs_of_another_run_are_refused():
    scen = [Scenario("s", "g", {"episode_steps": 20}, 1), Scenario("t", "g", {"episode_steps": 20, "Q1": 1e6}, 1)]
    policies = make_policies(["zero"])
    run = check_inputs(scen, policies)
    with pytest.raises(ValueError, match="configs are those of the scenarios"):
        evaluate(scen[:1], policies, optimum=False, configs=run)
    with pytest.raises(ValueError, match="env_overrides"):
        evaluate(scen, policies, optimum=False, configs=run, env_overrides={"thermal_model": "abs"})
    with pytest.raises(ValueError, match="lack the agents"):
        evaluate(scen, make_policies(["zero"], [_Agent("a", {})]), optimum=False, configs=run)
