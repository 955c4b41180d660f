"""``--workers`` and ``pareto --address``: the same numbers, bit for bit and in the same order, as
the run in one process; the flags refused before any work; the optimum cache shared by workers;
the peak memory and phase times recorded; ``bench compare``'s phases."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from train.cli import main

TINY_PARETO = ["pareto", "--episodes", "2", "--q1", "1e2", "1e8", "--env-kwargs", "episode_steps:200", "--no-progress"]


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """An empty optimum cache of the test's own (the workers inherit the variable)."""
    monkeypatch.setenv("EMA_DEGRADATION_CACHE", str(tmp_path / "cache"))


def _run(argv: list[str], capsys) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, out + err
    return out


def test_compare_with_two_workers_equals_one(tmp_path, capsys):
    runs = {}
    for w in ("1", "2"):
        out = _run(["compare", "--quick", "--horizon", "200", "--no-plots", "--no-progress", "--workers", w,
                    "-o", str(tmp_path / w)], capsys)
        assert "peak memory" in out
        runs[w] = json.loads((tmp_path / w / "results.json").read_text())
        timing = json.loads((tmp_path / w / "timing.json").read_text())
        assert timing["workers"] == int(w)
        assert timing["peak_rss_MB"]["self"] > 50  # a Python process with numpy: tens of MB at least
        assert {"agents_loaded", "rollouts", "optima", "writing"} <= set(timing["phases_s"])
        assert {"rollouts_analytic", "rollouts_agents", "rollouts_mpc"} <= set(timing["work_s"])
        if w == "2":  # the rollouts ran in worker processes (they have ended: their peak is counted)
            assert timing["peak_rss_MB"]["children"] > 50
    one, two = runs["1"]["rows"], runs["2"]["rows"]
    assert [(r["policy"], r["scenario"]) for r in one] == [(r["policy"], r["scenario"]) for r in two]
    assert len({r["policy"] for r in one}) > 10 and any(r["policy"] == "sac" for r in one)  # agents included
    assert one == two  # every number, bit for bit (JSON keeps float64 round-trip exact)
    assert runs["1"]["summary"] == runs["2"]["summary"]
    assert (tmp_path / "1" / "results.csv").read_bytes() == (tmp_path / "2" / "results.csv").read_bytes()


def test_pareto_with_two_workers_equals_one(tmp_path, capsys):
    for w in ("1", "2"):
        _run([*TINY_PARETO, "--workers", w, "-o", str(tmp_path / w)], capsys)
    one, two = (json.loads((tmp_path / w / "pareto.json").read_text())["points"] for w in ("1", "2"))
    assert len(one) == 2 * 6 and one == two
    assert (tmp_path / "1" / "pareto.csv").read_bytes() == (tmp_path / "2" / "pareto.csv").read_bytes()
    timing = json.loads((tmp_path / "2" / "timing.json").read_text())
    assert timing["workers"] == 2 and timing["peak_rss_MB"]["children"] > 50


def test_pareto_on_a_local_ray_equals_one_process(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    _run([*TINY_PARETO, "--workers", "1", "-o", str(tmp_path / "one")], capsys)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        address = ray.get_runtime_context().gcs_address  # host:port of this Ray's head
        out = _run([*TINY_PARETO, "--address", address, "-o", str(tmp_path / "ray")], capsys)
        assert f"Ray at {address}, 2 CPUs" in out
        assert ray.is_initialized()  # the command did not shut down a Ray it did not start
    finally:
        ray.shutdown()
    one, on_ray = (json.loads((tmp_path / d / "pareto.json").read_text())["points"] for d in ("one", "ray"))
    assert one == on_ray
    assert json.loads((tmp_path / "ray" / "timing.json").read_text())["address"] == address


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5"])
@pytest.mark.parametrize("command", ["compare", "evaluate", "pareto"])
def test_bad_workers_are_refused_before_any_work(tmp_path, capsys, command, value):
    out = tmp_path / "out"
    code = main([command, "--workers", value, "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"ema-degradation {command}: error: argument --workers: ")
    assert "positive integer" in err and repr(value) in err
    assert not out.exists()


@pytest.mark.parametrize("extra, message", [
    (["--address", "127.0.0.1:1", "--workers", "2"], "--workers sizes the worker processes of this machine"),
    (["--address", "no-port-here"], "--address no-port-here: not a Ray address"),
    (["--address", "127.0.0.1:1"], "--address 127.0.0.1:1: no Ray head answers there"),
])
def test_pareto_address_refused_before_any_work(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    code = main([*TINY_PARETO, *extra, "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_workers_share_the_optimum_cache(tmp_path):
    """Two pools on the same two workers solve the same episode at once: both get the optimum
    solved here in this process, and the cache holds it once, readable, with no temporary file."""
    from ema_env.config import make_config
    from train.evaluation.optimum import OptimumPool, certified_optimum, episode_start
    from train.evaluation.parallel import LocalPool, SharedOptimumPool

    cfg = make_config(thermal_model="abs", episode_steps=60)
    ref, z0 = episode_start(cfg, 7)
    cache = tmp_path / "shared"
    with LocalPool(2) as executor:
        a = SharedOptimumPool(executor, cache_dir=cache, shipped=False)
        b = SharedOptimumPool(executor, cache_dir=cache, shipped=False)
        ka, kb = a.submit(cfg, ref, z0), b.submit(cfg, ref, z0)
        got = [a.result(ka), b.result(kb)]
    here = certified_optimum(cfg, ref, z0)
    for opt in got:
        assert opt.J_star == here.J_star and opt.upper_bound == here.upper_bound and not opt.reason
    files = list((cache / "optimum").iterdir())
    assert [f.name for f in files] == [f"{ka}.json"]
    assert json.loads(files[0].read_text())["J_star"] == here.J_star
    again = OptimumPool(workers=0, cache_dir=cache, shipped=False)  # read back: nothing to solve
    assert again.result(again.submit(cfg, ref, z0)).J_star == here.J_star


def test_optimum_solved_on_another_disk_is_cached_here(tmp_path):
    """A worker whose disk is not this one (a Ray cluster without shared storage) writes nothing
    here: the pool writes the optimum it returns to this cache when it arrives."""
    from concurrent.futures import Future

    from ema_env.config import make_config
    from train.evaluation.optimum import certified_optimum, episode_start
    from train.evaluation.parallel import SharedOptimumPool

    class OtherDisk:
        def submit(self, fn, *args):
            job = Future()
            job.set_result(fn(*args[:-1], None))  # its path is not on this disk: nothing written there
            return job

    cfg = make_config(thermal_model="abs", episode_steps=60)
    ref, z0 = episode_start(cfg, 7)
    cache = tmp_path / "here"
    pool = SharedOptimumPool(OtherDisk(), cache_dir=cache, shipped=False)
    key = pool.submit(cfg, ref, z0)
    assert not (cache / "optimum").exists()
    opt = pool.result(key)
    assert opt.J_star == certified_optimum(cfg, ref, z0).J_star
    assert json.loads((cache / "optimum" / f"{key}.json").read_text())["J_star"] == opt.J_star


def test_bench_compare_reports_its_phases(tmp_path, capsys):
    path = tmp_path / "bench.json"
    out = _run(["bench", "compare", "--quick", "--horizon", "50", "--workers", "1", "--json", str(path)], capsys)
    assert "phase rollouts" in out
    rep = json.loads(path.read_text())["compare"]
    phases = rep["phases_s"]
    assert list(phases)[0] == "imports" and list(phases)[-1] == "other"
    assert {"imports", "configs", "agents_loaded", "rollouts", "optima", "plots", "writing"} <= set(phases)
    assert all(v >= 0 for v in phases.values()) and phases["imports"] > 0.05 and phases["agents_loaded"] > 0
    assert set(rep["rollouts_by_family_s"]) == {"analytic", "mpc", "agents"}
    # one worker: the families are the rollout phase, split (up to the loop's own bookkeeping)
    fam = sum(rep["rollouts_by_family_s"].values())
    assert fam <= phases["rollouts"] + 1e-6 and fam > 0.5 * phases["rollouts"]
    np.testing.assert_allclose(sum(phases.values()), rep["wall_s"], rtol=1e-9)
    assert set(rep["again"]["phases_s"]) == set(phases)  # the second run, with the kernels compiled
    zero = rep["zero_policy"]
    assert "agents_loaded" not in zero["phases_s"] or zero["phases_s"]["agents_loaded"] < phases["agents_loaded"]
    assert rep["ratios"]["wall_over_zero_policy"] == pytest.approx(rep["wall_s"] / zero["wall_s"])
    assert rep["ratios"]["wall_over_zero_policy"] > 1  # the suite does all the zero policy's work and more
    assert rep["peak_rss_MB"]["max"] > 50 and rep["goals"]["wall_s"] is None  # no goal for a capped horizon


def test_bench_flags_of_compare_only(tmp_path, capsys):
    code = main(["bench", "env", "--horizon", "50"])
    _, err = capsys.readouterr()
    assert code == 2 and "--horizon applies to bench compare" in err


def test_agents_travel_as_folders(tmp_path):
    """A loaded agent goes to a worker as its folder (absolute) and module, and loads there again
    to an agent that acts the same."""
    from ema_env.config import make_config
    from train.evaluation.parallel import AgentFolder
    from train.rl.agents import PRETRAINED_DIR, load_agent

    agent = load_agent(PRETRAINED_DIR / "td3")
    ref = AgentFolder.of(agent)
    assert ref is not None and Path(ref.path).is_absolute() and ref.module == "train.rl.agents"
    again = ref.load()
    assert again is not agent and ref.load() is again  # once per process
    cfg = make_config(**agent.env_kwargs)
    obs = np.random.default_rng(0).normal(size=(5, cfg.observation_space().shape[0]))
    np.testing.assert_array_equal(agent.rows(cfg, 5).act(0, obs, obs), again.rows(cfg, 5).act(0, obs, obs))
    assert AgentFolder.of(object()) is None


def _children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_killed_command_leaves_no_worker_behind(tmp_path):
    """compare with two workers killed with SIGKILL mid-run (a real process: its workers): its
    workers end too, and its output pipes close (a worker left running would hold them open)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen([sys.executable, "-m", "train", "compare", "--no-agents", "--no-progress", "--workers", "2",
                             "-o", str(tmp_path / "c")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    t0 = time.monotonic()
    workers: list[int] = []
    while len(workers) < 2:  # the two workers (the resource tracker is a child too)
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.2)
        workers = [p for p in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)  # returns: no worker holds the pipes
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{p}").exists() and Path(f"/proc/{p}/stat").read_text().split()[2] != "Z" for p in workers):
        assert time.monotonic() < deadline, f"workers {workers} outlived the command"
        time.sleep(0.1)


def test_a_killed_command_leaves_no_optimum_solver_behind(tmp_path):
    """compare with one worker solving optima (abs, episodes not in the shipped table, no disk
    cache) killed with SIGKILL while the solver process runs: the solver process ends too."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "PYTHONWARNINGS": "ignore", "EMA_DEGRADATION_CACHE": str(tmp_path / "cache")}
    proc = subprocess.Popen([sys.executable, "-m", "train", "compare", "--no-agents", "--policy", "exact", "--no-progress",
                             "--workers", "1", "--no-plots", "--no-cache", "--suite", "heldout", "--horizon", "2999",
                             "--env-kwargs", "thermal_model:abs", "-o", str(tmp_path / "c")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    t0 = time.monotonic()
    solvers: list[int] = []
    while not solvers:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.2)
        solvers = [p for p in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{p}").exists() and Path(f"/proc/{p}/stat").read_text().split()[2] != "Z" for p in solvers):
        assert time.monotonic() < deadline, f"solver processes {solvers} outlived the command"
        time.sleep(0.1)


def test_warm_ups_compile_in_parts_on_a_local_pool_only():
    """The warm-up parts: all three on a local pool of two workers for a run with agents (they end
    without error: numba's cache filled or read), none in this process or on one worker; an
    unknown part is refused by name."""
    from train.evaluation import make_policies, select_scenarios
    from train.evaluation.parallel import LocalPool
    from train.evaluation.protocol import WARM_UP_PARTS, start_warm_ups, warm_up

    scen = select_scenarios("quick", ["heldout_sine_00", "heldout_square_00"], 100)
    pols = make_policies(["exact", "paper", "classical"], [])
    assert start_warm_ups(None, scen, pols, networks=True) == {}
    with LocalPool(1) as one:
        assert start_warm_ups(one, scen, pols, networks=True) == {}
    with LocalPool(2) as pool:
        warm = start_warm_ups(pool, scen, pols, networks=True)
        assert tuple(warm) == WARM_UP_PARTS
        for future in warm.values():
            assert future.result(timeout=600) is None
        assert tuple(start_warm_ups(pool, scen, pols, networks=False)) == ("designs", "rollouts")
    with pytest.raises(ValueError, match="part must be one of"):
        warm_up("everything", scen[0], {}, pols)
