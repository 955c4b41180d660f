"""Requests that cannot be served are refused at once, before any folder is made or Ray started:
a Ray address that does not parse or where nothing listens (loopback only), more CPUs per run
than there are, a replay buffer larger than the machine's memory; and the hyperparameter errors
that used to surface late or not at all (``ent_coef: auto_x``, LSPI below one batch, ``Q1`` with
``q1_range``)."""

from __future__ import annotations

import os
import socket
import time

import pytest

from train.cli import main
from train.errors import UsageError
from train.ray_cluster import check_ray_request, parse_address


def _refused(capsys, argv, *needles, cmd=None):
    code = main(argv)
    _, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ema-degradation {cmd or argv[0]}: error:"), err
    for n in needles:
        assert n in lines[0], err
    return lines[0]


def _ray_started() -> bool:
    try:
        import ray
    except ImportError:
        return False
    return ray.is_initialized()


def _free_loopback_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_an_address_where_nothing_listens_is_refused_at_once(tmp_path, capsys, command):
    port = _free_loopback_port()
    extra = ["--no-report"] if command == "sweep" else ["--trials", "1"]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}", "127.0.0.1:1"):
        t0 = time.monotonic()
        _refused(capsys, [command, "--algo", "sac", "-n", "64", "-o", str(tmp_path / "o"), "--address", address,
                          *extra], f"--address {address}", "no Ray head answers there", "connection refused")
        assert time.monotonic() - t0 < 10
    assert not (tmp_path / "o").exists() and not _ray_started()


@pytest.mark.parametrize("address", ["bogus", "127.0.0.1", "127.0.0.1:0", "127.0.0.1:65536", "127.0.0.1:x",
                                     "ray://", ":6379", "http://127.0.0.1:6379"])
def test_an_address_that_does_not_parse_is_refused(tmp_path, capsys, address):
    _refused(capsys, ["sweep", "--algo", "sac", "-n", "64", "-o", str(tmp_path / "o"), "--address", address],
             f"--address {address}", "host:port")
    assert not (tmp_path / "o").exists()


def test_an_address_where_something_listens_passes_the_check():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        check_ray_request(f"127.0.0.1:{port}", None)
        check_ray_request(f"ray://127.0.0.1:{port}", None)
    assert parse_address("[::1]:6379") == ("::1", 6379)
    with pytest.raises(UsageError, match="--num-cpus"):
        check_ray_request("auto", 2)


def test_auto_without_a_running_cluster_is_refused_at_once(tmp_path, capsys, monkeypatch):
    pytest.importorskip("ray")
    from ray._private import services

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    try:
        services.canonicalize_bootstrap_address("auto")
    except ConnectionError:
        pass
    else:  # pragma: no cover - a Ray cluster runs on this machine
        pytest.skip("a Ray cluster is running here")
    _refused(capsys, ["sweep", "--algo", "sac", "-n", "64", "-o", str(tmp_path / "o"), "--address", "auto"],
             "--address auto", "no running Ray cluster")
    assert not (tmp_path / "o").exists() and not _ray_started()


def test_more_cpus_per_run_than_there_are_is_refused(tmp_path, capsys):
    _refused(capsys, ["sweep", "--algo", "sac", "-n", "64", "-o", str(tmp_path / "o"), "--num-cpus", "1",
                      "--cpus-per-run", "4"], "--cpus-per-run 4", "--num-cpus 1")
    cpus = os.cpu_count() or 1
    _refused(capsys, ["sweep", "--algo", "sac", "-n", "64", "-o", str(tmp_path / "o"), "--cpus-per-run",
                      str(cpus + 1)], f"--cpus-per-run {cpus + 1}", f"{cpus} CPUs", "--num-cpus")
    assert not (tmp_path / "o").exists() and not _ray_started()
    check_ray_request(None, 4, 4.0)
    check_ray_request(None, None, float(cpus))


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_an_existing_file_as_output_is_refused(tmp_path, capsys, command):
    f = tmp_path / "file"
    f.write_text("mine")
    _refused(capsys, [command, "--algo", "sac", "-n", "64", "-o", str(f)], "--out", "not a folder")
    assert f.read_text() == "mine"


def test_replay_buffer_estimate_is_sb3s_allocation():
    """The estimate against the bytes of a real ``ReplayBuffer`` of the same spaces (SAC, with and
    without stacked frames)."""
    from stable_baselines3.common.buffers import ReplayBuffer

    from train.rl.run_config import replay_buffer_bytes, resolve_config

    for algo, hp, n_envs in (("sac", {"buffer_size": 1000}, 1), ("sac", {"buffer_size": 1001, "frame_stack": 2}, 2)):
        cfg = resolve_config(algo, hyperparams=hp, n_envs=n_envs, timesteps=64)
        from ema_env.config import make_config

        env_cfg = make_config(**cfg["env_kwargs"])
        obs = env_cfg.observation_space()
        dim = obs.shape[0] * hp.get("frame_stack", 1)
        dtype = obs.dtype
        from gymnasium import spaces

        space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=dtype)
        rb = ReplayBuffer(hp["buffer_size"], space, env_cfg.action_space(), n_envs=n_envs)
        real = sum(a.nbytes for a in (rb.observations, rb.next_observations, rb.actions, rb.rewards, rb.dones,
                                      rb.timeouts))
        assert replay_buffer_bytes(algo, cfg["hyperparams"], env_cfg, n_envs) == real, algo


def test_a_replay_buffer_larger_than_memory_is_refused_before_the_run_folder(tmp_path, capsys):
    line = _refused(capsys, ["train", "--algo", "sac", "-n", "64", "--hyperparams", "buffer_size:1e11", "-o",
                             str(tmp_path / "r")], "buffer_size", "TiB", "memory")
    assert not (tmp_path / "r").exists()
    phys = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert "give buffer_size <=" in line
    limit = int(line.rsplit("<=", 1)[1])
    assert 0 < limit * 100 <= phys  # at least 100 bytes per transition


def test_the_default_buffer_size_is_named_and_its_limit_computed_per_transition(monkeypatch):
    """A file without buffer_size: the message names the algorithm's default (SAC's 1e6) and the
    bytes of one transition, so the limit it gives is the memory over those bytes."""
    import train.rl.run_config as rc
    from ema_env.config import make_config

    config = make_config()
    per = rc.replay_buffer_bytes("sac", {"buffer_size": 1000}, config, 1) // 1000
    monkeypatch.setattr(rc, "_physical_memory", lambda: 10**6)
    with pytest.raises(UsageError) as exc:
        rc._check_replay_buffer("sac", {}, config, 1, "f.yml")
    msg = str(exc.value)
    assert "buffer_size 1000000 needs" in msg and f"({per} bytes per transition)" in msg, msg
    assert msg.endswith(f"give buffer_size <= {10**6 // per}"), msg


def test_ent_coef_auto_must_carry_a_positive_number(tmp_path, capsys):
    for bad in ("auto_x", "auto_-1", "auto_", "autox"):
        _refused(capsys, ["train", "--algo", "sac", "-n", "64", "--hyperparams", f"ent_coef:{bad}", "-o",
                          str(tmp_path / "r")], "ent_coef", "'auto_<positive number>'", repr(bad))
    assert not (tmp_path / "r").exists()
    from train.rl.hyperparams import check_hyperparams

    for good in ("auto", "auto_0.1", "auto_1e-3", 0.0, 0.2):
        check_hyperparams("sac", {"ent_coef": good}, "f")


def test_lspi_below_one_batch_is_refused(tmp_path, capsys):
    _refused(capsys, ["train", "--algo", "lspi", "-n", "100", "-o", str(tmp_path / "r")], "n_timesteps", "100",
             "n_steps × n_envs = 1000 × 16 = 16000")
    assert not (tmp_path / "r").exists()


def test_lspi_says_when_it_trains_more_than_asked(tmp_path, capsys):
    from train.rl.trainer import read_metrics

    code = main(["train", "--algo", "lspi", "-n", "100", "--n-envs", "2", "--hyperparams", "n_steps:40",
                 "--env-kwargs", "episode_steps:40", "preview_steps:5", "--eval-env-kwargs", "episode_steps:40",
                 "--eval-episodes", "1", "--test-episodes", "0", "--eval-freq", "0", "--verbose", "0",
                 "-o", str(tmp_path / "r")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "for 100 timesteps (in fact 160: whole batches of n_steps × n_envs)" in out
    assert read_metrics(tmp_path / "r")["timesteps"] == 160


def test_q1_with_q1_range_is_refused(tmp_path, capsys):
    _refused(capsys, ["train", "--algo", "lspi_q1", "-n", "100000", "--env-kwargs", "Q1:1e8", "-o",
                      str(tmp_path / "r")], "Q1 (100000000.0)", "q1_range", "both given")
    _refused(capsys, ["train", "--algo", "sac", "-n", "64", "--env-kwargs", "Q1:1e8", "q1_range:(1e2,1e9)",
                      "-o", str(tmp_path / "r")], "--env-kwargs", "Q1", "q1_range")
    _refused(capsys, ["train", "--algo", "lspi_q1", "-n", "100000", "--eval-env-kwargs", "Q1:1e8", "-o",
                      str(tmp_path / "r")], "--eval-env-kwargs", "Q1", "q1_range")
    assert not (tmp_path / "r").exists()
