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
