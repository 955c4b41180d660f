"""Aggregation statistics of the RL report against hand computations."""

import numpy as np
import pytest

from train.report import iqm, iqm_ci


def test_iqm_is_mean_of_middle_half():
    x = np.array([10.0, 1.0, 3.0, 2.0, 100.0, 4.0, 5.0, 6.0])  # sorted: 1 2 3 4 5 6 10 100
    assert iqm(x) == pytest.approx(np.mean([3.0, 4.0, 5.0, 6.0]))


def test_iqm_ci_brackets_the_iqm_and_is_reproducible():
    x = np.random.default_rng(0).normal(1.2, 0.1, size=9)
    lo, hi = iqm_ci(x)
    assert lo <= iqm(x) <= hi
    assert (lo, hi) == iqm_ci(x)
    assert iqm_ci(np.array([2.0, 2.0, 2.0])) == (2.0, 2.0)


def test_markdown_of_a_suite_without_held_out_episodes():
    """``report --suite fig2`` has no held-out block: the table still renders, its RMSE and peak
    temperature cells empty, the J / J* cells those of the report (this crashed with KeyError)."""
    from train.report import to_markdown

    stat = lambda v: {"values": [v], "mean": v, "std": 0.0, "iqm": v, "iqm_ci95": [v, v], "best": v}  # noqa: E731
    rep = {"by_thermal_model": {"linear": {
        "analytic": {"exact": {"fig2_q1=1e8": {"J_ratio": 1.0, "rmse": 0.1, "peak_temperature": 0.2}}},
        "agents": {"sac": {"seeds": 1, "fig2_q1=1e8": {"J_ratio": stat(1.234), "rmse": stat(0.1),
                                                        "peak_temperature": stat(0.2)},
                           "timesteps": [100], "wall_time_s": [5.0]}},
    }}}
    md = to_markdown(rep)
    assert "| exact | – | 1 | – | – | – | – |" in md
    assert "| sac (IQM [95 % CI]) | 1 | 1.234 [1.234, 1.234] (best 1.234) | – | – | 100 | 5 |" in md


def _exact_lqt_cost(env_kwargs: dict, seed: int) -> float:
    """J of the exact finite-horizon LQT on one gym env (float64 observations and actions), summed
    here from the env's rewards; it is J* on the linear model when no input saturates (asserted)."""
    import gymnasium as gym

    from controllers import LQTPolicy

    env = gym.make("EMADegradation-v0", **env_kwargs, observation_dtype=np.float64)
    limit = env.unwrapped.config.action_limit
    obs, _ = env.reset(seed=seed)
    design = LQTPolicy(env, method="exact").design(env.unwrapped.reference_trajectory)
    J, k, done = 0.0, 0, False
    while not done:
        u = float(np.asarray(design.control(k, obs[:6])).reshape(-1)[0])
        assert abs(u) < limit  # unsaturated: the exact LQT is the optimum of this episode
        obs, reward, terminated, truncated, _ = env.step(np.array([u / limit]))
        J, k, done = J - float(reward), k + 1, terminated or truncated
    return J


def test_report_cli_writes_the_tables_and_the_command(tmp_path, run_cli):
    """``ema-degradation report RUN --suite quick --horizon 60 --no-progress``: report.json and
    report.md, the command as typed, the run's steps; and the agent's ``J / J*`` per scenario is
    an independent computation: the loaded agent rolled out here on single gym envs (the
    scenario's kwargs, the agent's preview window, the scenario's seed; J = −Σ reward), over the
    exact LQT's cost of the same episode on a gym env (J* of the linear model), the held-out
    value the mean over the held-out episodes."""
    import json

    import gymnasium as gym
    from rollout import episode_cost
    from test_baselines import _train

    from train.evaluation import select_scenarios
    from train.rl.agents import load_agent

    run = tmp_path / "rl"
    _train("lspi", run, 2 * 40, "n_envs:2", "n_steps:40", env=("preview_steps:5",))
    out = tmp_path / "rep"
    code, _, err = run_cli("report", str(run), "--suite", "quick", "--horizon", "60", "--no-progress", "--out", str(out))
    assert code == 0, err
    rep = json.loads((out / "report.json").read_text())
    assert rep["command"] == f"ema-degradation report {run} --suite quick --horizon 60 --no-progress --out {out}"
    assert "lspi (IQM" in (out / "report.md").read_text()
    block = rep["by_thermal_model"]["linear"]
    lspi = block["agents"]["lspi"]
    assert lspi["seeds"] == 1 and lspi["timesteps"] == [80]

    agent = load_agent(run)
    assert agent.env_kwargs == {"episode_steps": 40, "preview_steps": 5}
    scen = select_scenarios("quick", None, 60)
    assert [s.name for s in scen] == ["fig2_q1=1e2", "fig2_q1=1e8", "fig2_q1=1e9", "heldout_random_steps_00",
                                      "heldout_random_steps_01", "heldout_square_00", "heldout_square_01",
                                      "heldout_sine_00"]
    ratios, stars = {}, {}
    for sc in scen:
        assert sc.env_kwargs["episode_steps"] == 60
        J = episode_cost(gym.make("EMADegradation-v0", **sc.env_kwargs, preview_steps=5), agent, sc.seed)
        stars[sc.name] = _exact_lqt_cost(sc.env_kwargs, sc.seed)
        ratios[sc.name] = J / stars[sc.name]
    for sc in scen[:3]:  # a paper scenario: one episode
        assert lspi[sc.name]["J_ratio"]["values"] == [pytest.approx(ratios[sc.name], rel=1e-5)], sc.name
        assert block["analytic"]["exact"][sc.name]["J"] == pytest.approx(stars[sc.name], rel=1e-9)
        assert block["analytic"]["exact"][sc.name]["J_ratio"] == pytest.approx(1.0, rel=1e-9)
    held = [ratios[s.name] for s in scen[3:]]
    assert block["analytic"]["exact"]["heldout"]["J"] == pytest.approx(np.mean([stars[s.name] for s in scen[3:]]),
                                                                       rel=1e-9)
    assert lspi["heldout"]["J_ratio"]["values"] == [pytest.approx(np.mean(held), rel=1e-5)]
    assert max(held) > 1.0 + 1e-3  # an 80-step agent is not the optimum: the ratio is not 1 by construction
