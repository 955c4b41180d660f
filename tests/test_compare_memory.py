"""The memory of the main job: a unit of the evaluation reduces each episode to its metrics as it
completes and ships back only the thinned trajectories a plot draws; the plot of the thinned
trajectories is the plot of the whole episodes; the run's peak memory adds up its processes."""

from __future__ import annotations

import json
import pickle
import tracemalloc

import numpy as np
import pytest

import train.evaluation.protocol as protocol
import train.evaluation.rollout as rollout
from train.cli import main
from train.evaluation import make_policies
from train.evaluation.metrics import episode_metrics
from train.evaluation.plots import MAX_POINTS, plot_trajectories
from train.evaluation.policies import AnalyticRows, design_policies
from train.evaluation.protocol import check_inputs, plan_units, run_unit
from train.evaluation.rollout import Trace, simulate
from train.evaluation.scenarios import Scenario

ANALYTIC = ["exact", "exact_inf", "paper", "paper_inf", "causal", "classical", "classical_inf", "zero"]


def _group(steps: int) -> list[Scenario]:
    """Three scenarios that differ only in Q1: one group, one episode (as Fig. 3's)."""
    kw = dict(reference="constant", reference_kwargs={"value": 1.0}, episode_steps=steps, terminal_cost=True)
    return [Scenario(f"s_q1={q1:g}", "test", {**kw, "Q1": q1}, seed=0) for q1 in (1e2, 1e8, 1e9)]


def _unit(steps: int):
    scen = _group(steps)
    pols = make_policies(ANALYTIC)
    run = check_inputs(scen, pols, {})
    (unit,) = plan_units(scen, pols, {})
    assert unit.members == (0, 1, 2)
    return scen, pols, run


def _one_batch_metrics(scen, pols, run) -> list[dict[str, dict[str, float]]]:
    """Every policy of every scenario as the rows of ONE simulation under the first scenario's
    configuration, each episode recosted under its own scenario's (the evaluation's definition)."""
    base = run.scenarios[0]
    designed = [design_policies(pols, cfg)[0] for cfg in run.scenarios]
    eps = simulate(base, scen[0].seed, [AnalyticRows([p for d in designed for p in d], base)])
    out: list[dict[str, dict[str, float]]] = [{} for _ in scen]
    for r, ep in enumerate(eps):
        i, name = divmod(r, len(ANALYTIC))
        cfg = run.scenarios[i]
        out[i][ANALYTIC[name]] = episode_metrics(ep if i == 0 else ep.recosted(cfg), cfg)
    return out


def test_unit_peak_memory_is_a_few_chunks_and_its_metrics_those_of_one_batch(monkeypatch):
    """24 rows of 20000 steps (laws, trajectories and their copies: ~125 MB held at once when they
    run as one batch) within a 1 MB chunk budget: the unit's traced peak stays far below that, and
    every metric is the one of the single batched simulation, to the bit."""
    scen, pols, run = _unit(20_000)
    expected = _one_batch_metrics(scen, pols, run)
    monkeypatch.setattr(rollout, "CHUNK_BYTES", 2**20, raising=False)
    monkeypatch.setattr(protocol, "CHUNK_BYTES", 2**20, raising=False)
    tracemalloc.start()
    try:
        res = run_unit(scen, list(run.scenarios), pols, [False] * 3, [3])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40e6, f"traced peak {peak / 1e6:.0f} MB"
    assert res.metrics == expected
    assert res.episodes == [{}, {}, {}] and res.unavailable == [{}, {}, {}]


def test_kept_episodes_come_back_thinned_for_the_plot():
    """A kept scenario's episodes travel as traces of every s-th sample (s = (N + 1) // points):
    the whole episode's states and references at those samples, and a pickle far smaller than
    the episodes'."""
    steps, points = 6000, 500
    scen, pols, run = _unit(steps)
    res = run_unit(scen, list(run.scenarios), pols, [False, True, False], [3], points=points)
    assert res.episodes[0] == {} and res.episodes[2] == {}
    kept = res.episodes[1]
    assert set(kept) == set(ANALYTIC) and all(isinstance(t, Trace) for t in kept.values())
    stride = (steps + 1) // points
    cfg = run.scenarios[1]
    pol = design_policies(make_policies(["exact"]), cfg)[0]
    whole = simulate(cfg, scen[1].seed, [AnalyticRows(pol, cfg)])[0]
    trace = kept["exact"]
    assert trace.stride == stride and trace.length == steps + 1
    np.testing.assert_array_equal(trace.Z, whole.Z[::stride])
    np.testing.assert_array_equal(trace.r, whole.r[::stride])
    assert res.metrics[1]["exact"] == episode_metrics(whole, cfg)
    episodes_bytes = len(ANALYTIC) * 8 * (13 * steps + 7)  # what whole episodes would carry (Z, U, 5 terms)
    assert len(pickle.dumps(res)) < episodes_bytes / 5


def test_plot_of_traces_is_the_plot_of_the_episodes(tmp_path):
    """The decimation of a long episode (N + 1 > MAX_POINTS: every other sample) drawn from
    traces thinned with the evaluation's stride: the same PNG, byte for byte."""
    steps = 2 * MAX_POINTS + 10
    scen = _group(steps)[1:2]
    cfg = check_inputs(scen, make_policies(["exact", "zero"]), {}).scenarios[0]
    pols = design_policies(make_policies(["exact", "zero"]), cfg)[0]
    eps = simulate(cfg, 0, [AnalyticRows(pols, cfg)])
    stride = protocol.trace_stride(cfg, MAX_POINTS)
    assert stride == 2
    whole = plot_trajectories(tmp_path / "whole.png", {"p": {"exact": eps[0], "zero": eps[1]}}, cfg.model.dt, "t")
    thin = plot_trajectories(tmp_path / "thin.png", {"p": {"exact": eps[0].thinned(stride), "zero": eps[1].thinned(stride)}},
                             cfg.model.dt, "t")
    assert whole.read_bytes() == thin.read_bytes()
    with pytest.raises(ValueError, match="different strides"):
        plot_trajectories(tmp_path / "bad.png", {"p": {"a": eps[0].thinned(2), "b": eps[1].thinned(3)}}, 0.01, "t")


def test_peak_memory_adds_up_the_processes(tmp_path, monkeypatch, capsys):
    """With two workers the run's peak is reported as this process's plus its workers' (each
    sampled), at least the command's and its largest worker's together, beside the fullest
    sampled instant."""
    monkeypatch.setenv("EMA_DEGRADATION_CACHE", str(tmp_path / "cache"))
    code = main(["compare", "--quick", "--horizon", "50", "--no-plots", "--no-agents", "--no-progress",
                 "--workers", "2", "-o", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    peak = json.loads((tmp_path / "out" / "timing.json").read_text())["peak_rss_MB"]
    assert peak["children"] > 50  # a worker with numpy and numba
    assert peak["total"] >= peak["self"] + peak["children"] - 1e-6
    assert peak["concurrent"] is not None and 0 < peak["concurrent"] <= peak["total"] + 1e-6
    assert f"peak memory {peak['total']:.0f} MB at most in all" in out
