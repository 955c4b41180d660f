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
