"""The shipped agents in ``train/pretrained/``: they load, ``ema-degradation compare`` picks them
up (those trained on the thermal model being compared), and they reproduce the numbers that
``docs/results.md`` reports for them.

The reference numbers are the committed outputs of the two commands of ``docs/results.md``
(``docs/results/compare_linear/results.json`` and ``docs/results/compare_abs/results.json``);
here 7 of the held-out episodes (every kind of reference) are evaluated again from the shipped files, and ``J`` of every agent
and of the exact LQT must match (deterministic policies on fixed episodes: identical on this
machine; 1e-6 relative allows for other BLAS kernels on another CPU, far below the 3 decimals
that ``docs/results.md``'s generated tables show).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "train" / "pretrained"
RECORDS = {"linear": ROOT / "docs" / "results" / "compare_linear" / "results.json",
           "abs": ROOT / "docs" / "results" / "compare_abs" / "results.json"}
#: the algorithms shipped per thermal model (``lspi_q1``, conditioned on ``Q1``: linear model only)
ALGOS = {"linear": ("ppo", "sac", "td3", "lspi", "lspi_q1", "ars", "residual_lspi"),
         "abs": ("ppo", "sac", "td3", "lspi", "ars", "residual_lspi")}


def _shipped(thermal: str) -> list[Path]:
    from train.compare import split_by_thermal_model
    from train.rl.agents import find_agents

    return split_by_thermal_model(find_agents(PRETRAINED), thermal)[0]


@functools.cache
def _docs_build():
    """docs/build.py as a module (loaded once)."""
    spec = importlib.util.spec_from_file_location("docs_build", ROOT / "docs" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fmt(value: float) -> str:
    """A number as docs/build.py writes it into the tables."""
    return _docs_build().fmt(value)


def _documented_table(block: str) -> tuple[list[str], dict[str, list[str]]]:
    """The header and the rows (by first cell) of the generated table ``block`` of docs/results.md."""
    text = (ROOT / "docs" / "results.md").read_text()
    m = re.search(rf"<!-- BEGIN generated: {re.escape(block)} -->\n(.*?)<!-- END generated: {re.escape(block)} -->",
                  text, re.DOTALL)
    assert m, f"docs/results.md has no generated block {block}"
    lines = [[c.strip() for c in line.strip().strip("|").split("|")] for line in m.group(1).splitlines()
             if line.startswith("|")]
    return lines[0], {cells[0]: cells for cells in lines[2:]}


def _name(folder: Path) -> str:
    """The name an agent has in compare's tables: its folder's."""
    return folder.name


@pytest.mark.parametrize("thermal", sorted(RECORDS))
def test_one_agent_per_algorithm_and_thermal_model(thermal):
    folders = _shipped(thermal)
    algos = sorted(yaml.safe_load((f / "config.yml").read_text())["algo"] for f in folders)
    assert algos == sorted(ALGOS[thermal])
    for f in folders:
        for name in ("model.zip", "vecnormalize.pkl", "config.yml"):
            assert (f / name).is_file()
        assert (f / "model.zip").stat().st_size < 1_000_000  # small enough to commit
        cfg = yaml.safe_load((f / "config.yml").read_text())
        assert f"train --algo {cfg['algo']}" in cfg["command"]  # the command that trained it


@pytest.mark.parametrize("thermal", sorted(RECORDS))
def test_shipped_agents_reproduce_documented_numbers(thermal):
    from train.evaluation import evaluate, make_policies, select_scenarios

    record = json.loads(RECORDS[thermal].read_text())
    folders = _shipped(thermal)
    names = {_name(f) for f in folders}
    assert names <= set(record["policies"]), (names, record["policies"])
    documented = {(r["policy"], r["scenario"]): r for r in record["rows"]}
    # 7 of the 20 held-out episodes (every kind of reference): enough to show that the shipped files
    # reproduce the record, at a third of the cost
    scen = [s for s in select_scenarios("heldout", None, None)
            if s.name.endswith(("_00", "_01")) or s.name == "heldout_random_steps_02"]
    overrides = {"thermal_model": thermal} if thermal != "linear" else {}
    assert record["env_overrides"] == overrides
    from train.rl.agents import load_agent

    res = evaluate(scen, make_policies(["exact"], [load_agent(f) for f in folders]), env_overrides=overrides,
                   progress=False)
    checked = 0
    for row in res["rows"]:
        ref = documented[(row["policy"], row["scenario"])]
        assert row["J"] == pytest.approx(ref["J"], rel=1e-6), (row["policy"], row["scenario"])
        assert row["J_ratio"] == pytest.approx(ref["J_ratio"], rel=1e-6)
        assert row["peak_temperature"] == pytest.approx(ref["peak_temperature"], rel=1e-6)
        checked += 1
    assert checked == len(scen) * (1 + len(folders))

    # docs/results.md's generated J / J* table shows each shipped agent's held-out value as the record has it
    summary = {(s["policy"], s["scenario"]): s for s in record["summary"]}
    header, rows = _documented_table(f"compare-{thermal}-j")
    for name in names:
        assert f"`{name}`" in rows, (name, sorted(rows))
        assert rows[f"`{name}`"][header.index("heldout")] == _fmt(summary[(name, "heldout")]["J_ratio"]), name


def test_compare_picks_up_the_shipped_agents(tmp_path, run_cli):
    """``compare`` evaluates the linear-model agents and says it skips the abs-model ones."""
    out = tmp_path / "c"
    code, stdout, err = run_cli("compare", "--scenarios", "heldout_random_steps_00", "--policy", "exact",
                                "--horizon", "300", "--no-plots", "--no-progress", "--out", str(out))
    assert code == 0, err
    record = json.loads((out / "results.json").read_text())
    linear, abs_ = {_name(f) for f in _shipped("linear")}, {f.name for f in _shipped("abs")}
    assert set(record["policies"]) == {"exact"} | linear
    for name in abs_:
        assert f"skipping agent {name}" in stdout
