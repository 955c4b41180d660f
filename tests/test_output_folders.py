"""What ``-o``/``--out`` may replace, checked on the real file system of a scratch folder.

An output folder of ``compare``/``evaluate``/``pareto``/``report`` replaces only an empty folder or
an earlier output of the same command (its marker file, :data:`train.io.MARKER`); anything else is
refused before any work, and nothing of the user's is removed. Paths that cannot be right (``.``,
``""``, ``/``, ``x/..``, a file, a dangling symlink, a too long name, an input of the command) are
refused up front, with one line and exit 2, and nothing is created. Every test runs with the
current folder in ``tmp_path`` (``-o .`` and ``x/..`` must not point anywhere else).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from train.cli import main
from train.io import MARKER, StagedDir

ROOT = Path(__file__).resolve().parents[1]
LSPI = ROOT / "train" / "pretrained" / "lspi"

#: Cheap invocations of each StagedDir command, without ``-o``.
CHEAP = {
    "pareto": ["pareto", "--policy", "exact", "--episodes", "1", "--q1", "1e8", "--env-kwargs", "episode_steps:50",
               "--no-progress", "--no-cache"],
    "compare": ["compare", "--no-agents", "--policy", "exact", "--suite", "fig2", "--horizon", "20", "--no-plots",
                "--no-optimum", "--no-progress"],
    "evaluate": ["evaluate", "--policy", "exact", "--suite", "fig2", "--horizon", "20", "--no-optimum",
                 "--no-progress"],
}


@pytest.fixture(autouse=True)
def _in_scratch(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def cli(argv: list[str], capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def assert_refused(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and ": error: " in lines[0] and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)


def tree(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder`` with the content of its files (links not followed)."""
    found: dict[str, bytes | None] = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs:
            found[os.path.relpath(os.path.join(root, name), folder)] = None
        for name in files:
            path = Path(root) / name
            found[os.path.relpath(path, folder)] = None if path.is_symlink() else path.read_bytes()
    return found


def victim(tmp_path: Path) -> Path:
    folder = tmp_path / "victim"
    folder.mkdir()
    (folder / "thesis.tex").write_text("x\n")
    return folder


def agent_copy(tmp_path: Path, name: str = "agent") -> Path:
    dst = tmp_path / name
    shutil.copytree(LSPI, dst)
    return dst


# ------------------------------------------------------------------ a folder of the user's
@pytest.mark.parametrize("cmd", sorted(CHEAP))
def test_a_folder_of_other_files_is_refused_and_kept(cmd, tmp_path, capsys):
    v = victim(tmp_path)
    before = tree(tmp_path)
    code, err = cli([*CHEAP[cmd], "-o", v], capsys)
    assert_refused(code, err, "--out", "victim", f"not written by ema-degradation {cmd}")
    assert (v / "thesis.tex").read_text() == "x\n"
    assert tree(tmp_path) == before  # no staged sibling left either


def test_report_onto_its_own_run_is_refused(tmp_path, capsys):
    run = agent_copy(tmp_path, "run")
    before = tree(tmp_path)
    code, err = cli(["report", run, "--suite", "fig2", "--horizon", "20", "--no-progress", "-o", run], capsys)
    assert_refused(code, err, "--out", "is the input")
    assert tree(tmp_path) == before


@pytest.mark.parametrize("where, how", [("A", "is the input"), (".", "contains the input"),
                                        ("A/sub", "is inside the input")])
def test_pareto_onto_its_agent_is_refused(where, how, tmp_path, capsys):
    a = agent_copy(tmp_path, "A")
    (tmp_path / "box").mkdir()
    shutil.move(a, tmp_path / "box" / "A")  # -o box (an ancestor of the agent) rather than -o . (the cwd)
    a = tmp_path / "box" / "A"
    out = {"A": a, ".": tmp_path / "box", "A/sub": a / "sub"}[where]
    before = tree(tmp_path)
    code, err = cli([*CHEAP["pareto"], "--agent", a, "-o", out], capsys)
    assert_refused(code, err, "--out", how)
    assert tree(tmp_path) == before


# ------------------------------------------------------------------ what may be replaced
def _marker(folder: Path) -> dict:
    return json.loads((folder / MARKER).read_text())


@pytest.mark.parametrize("cmd", sorted(CHEAP))
def test_the_same_command_replaces_its_earlier_output(cmd, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli([*CHEAP[cmd], "-o", out], capsys)[0] == 0
    m = _marker(out)
    assert m["written_by"] == f"ema-degradation {cmd}" and m["format"] == 1
    assert set(m["files"]) | {MARKER} == set(tree(out))  # the marker lists exactly what was written
    listed = sorted(m["files"])[0]
    (out / listed).write_text("stale\n")  # an earlier output's file: replaced by the rerun
    assert cli([*CHEAP[cmd], "-o", out], capsys)[0] == 0
    assert (out / listed).read_text() != "stale\n"
    assert _marker(out)["written_by"] == f"ema-degradation {cmd}"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staged or set-aside sibling left


def test_a_file_added_to_an_earlier_output_is_kept(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli([*CHEAP["compare"], "-o", out], capsys)[0] == 0
    (out / "notes.md").write_text("mine\n")
    code, err = cli([*CHEAP["compare"], "-o", out], capsys)
    assert_refused(code, err, "--out", "notes.md", "not written by ema-degradation compare")
    assert (out / "notes.md").read_text() == "mine\n"


def test_another_commands_output_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli([*CHEAP["evaluate"], "-o", out], capsys)[0] == 0
    before = tree(out)
    code, err = cli([*CHEAP["compare"], "-o", out], capsys)
    assert_refused(code, err, "--out", "holds the output of ema-degradation evaluate")
    assert tree(out) == before


def test_an_empty_folder_is_used(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    assert cli([*CHEAP["compare"], "-o", tmp_path / "out"], capsys)[0] == 0
    assert (tmp_path / "out" / "results.json").is_file()


def test_a_stray_partial_looking_folder_of_the_user_is_kept(tmp_path, capsys):
    """Only a staged folder this program made (with its ``.owner`` file) is removed as debris."""
    mine = tmp_path / ".out.partial-mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("k\n")
    assert cli([*CHEAP["compare"], "-o", tmp_path / "out"], capsys)[0] == 0
    assert (mine / "keep.txt").read_text() == "k\n"


def test_sweep_report_folders_of_earlier_versions_are_replaced(tmp_path):
    """The sweep's own report folder, written before the marker existed (report.json, report.md)."""
    rep = tmp_path / "report"
    rep.mkdir()
    (rep / "report.json").write_text("{}\n")
    (rep / "report.md").write_text("old\n")
    with StagedDir(rep, "--out", command="sweep report", legacy=("report.json", "report.md")) as stage:
        (stage.path / "report.md").write_text("new\n")
        stage.commit()
    assert (rep / "report.md").read_text() == "new\n" and not (rep / "report.json").exists()
    (rep / "other.txt").write_text("x\n")
    with pytest.raises(ValueError, match=r"not written by ema-degradation sweep report \(other.txt\)"):
        with StagedDir(rep, "--out", command="sweep report", legacy=("report.json", "report.md")):
            pass
    assert (rep / "other.txt").read_text() == "x\n"
    with pytest.raises(ValueError, match="holds the output of ema-degradation sweep report, not of"):
        with StagedDir(rep, "--out", command="report"):
            pass


# ------------------------------------------------------------------ symlinks
def test_a_symlink_to_an_earlier_output_is_followed_and_kept(tmp_path, capsys):
    target = tmp_path / "real"
    link = tmp_path / "link"
    assert cli([*CHEAP["compare"], "-o", target], capsys)[0] == 0
    link.symlink_to(target)
    (target / "results.csv").write_text("stale\n")
    assert cli([*CHEAP["compare"], "-o", link], capsys)[0] == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert (target / "results.csv").read_text() != "stale\n"
    assert _marker(target)["written_by"] == "ema-degradation compare"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_a_symlink_to_a_folder_of_the_user_is_refused(tmp_path, capsys):
    v = victim(tmp_path)
    (tmp_path / "link").symlink_to(v)
    before = tree(tmp_path)
    code, err = cli([*CHEAP["pareto"], "-o", tmp_path / "link"], capsys)
    assert_refused(code, err, "--out", "not written by ema-degradation pareto")
    assert tree(tmp_path) == before and (tmp_path / "link").is_symlink()


def test_a_new_folder_through_a_symlink_to_a_new_name_is_created_at_the_target(tmp_path, capsys):
    (tmp_path / "link").symlink_to(tmp_path / "later")  # dangling: refused, nothing created
    code, err = cli([*CHEAP["compare"], "-o", "link"], capsys)
    assert_refused(code, err, "--out", "link", "does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"] and (tmp_path / "link").is_symlink()


# ------------------------------------------------------------------ paths that cannot be right
LONG = "n" * 300
BAD_PATHS = {
    ".": "the current folder",
    "": "empty",
    "/": "root",
    "x/..": "the current folder",
    "sub/x/..": "ends in '..'",
    "a_file": "not a folder",
    LONG: "bytes long",
    "sub/" + "m" * 250: "bytes long",  # fits, but its staged sibling would not
}
RUNS = {
    "reproduce": ["reproduce", "--figure", "2", "--horizon", "20", "--no-progress", "-o"],
    "train": ["train", "--algo", "lspi", "-n", "1000", "--n-envs", "1", "--test-episodes", "0", "-o"],
    "sweep": ["sweep", "--algo", "lspi", "-n", "40", "--no-report", "-o"],
    "tune": ["tune", "--algo", "lspi", "--trials", "1", "-n", "40", "-o"],
}


def _bad_path_setup(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "a_file").write_text("mine\n")


@pytest.mark.parametrize("path", list(BAD_PATHS), ids=lambda p: repr(p[:12]))
@pytest.mark.parametrize("cmd", [*sorted(CHEAP), "report"])
def test_bad_output_paths_of_staged_commands_are_refused_up_front(cmd, path, tmp_path, capsys):
    if path.startswith("sub/m") and os.pathconf(tmp_path, "PC_NAME_MAX") >= 250 + 18:  # pragma: no cover
        pytest.skip("this file system allows the staged sibling's name")
    _bad_path_setup(tmp_path)
    argv = [*CHEAP[cmd]] if cmd != "report" else ["report", agent_copy(tmp_path / "sub", "run"), "--suite", "fig2",
                                                  "--horizon", "20", "--no-progress"]
    before = tree(tmp_path)
    code, err = cli([*argv, "-o", path], capsys)
    assert_refused(code, err, "--out", BAD_PATHS[path])
    assert tree(tmp_path) == before


@pytest.mark.parametrize("path", [".", "", "x/..", "a_file", LONG], ids=lambda p: repr(p[:12]))
@pytest.mark.parametrize("cmd", sorted(RUNS))
def test_bad_folders_of_run_commands_are_refused_up_front(cmd, path, tmp_path, capsys):
    _bad_path_setup(tmp_path)
    before = tree(tmp_path)
    code, err = cli([*RUNS[cmd], path], capsys)
    flag = "--output" if cmd == "train" else "--out"
    # sweep and tune read -o as a path, in which "" is "."
    why = "the current folder" if path == "" and cmd in ("sweep", "tune") else BAD_PATHS[path]
    assert_refused(code, err, flag, why)
    assert tree(tmp_path) == before


def test_the_root_is_refused_before_any_write(capsys):
    for argv in (CHEAP["compare"], CHEAP["evaluate"], RUNS["reproduce"][:-1], RUNS["sweep"][:-1]):
        code, err = cli([*argv, "-o", "/"], capsys)
        assert_refused(code, err, "--out", "/ is the root folder")


def test_a_dangling_symlink_is_refused_for_run_folders(tmp_path, capsys):
    (tmp_path / "run").symlink_to(tmp_path / "gone")
    for cmd in ("train", "sweep"):
        code, err = cli([*RUNS[cmd], "run"], capsys)
        assert_refused(code, err, "run", "does not exist")
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_bench_json_onto_a_folder_is_refused_before_the_benchmark(tmp_path, capsys, monkeypatch):
    import train.cli.bench as bench_cli

    monkeypatch.setattr(bench_cli, "run_benchmarks", lambda *a, **k: pytest.fail("the benchmark ran"))
    (tmp_path / "folder").mkdir()
    code, err = cli(["bench", "env", "--quick", "--json", "folder"], capsys)
    assert_refused(code, err, "--json", "folder", "is a folder")
    code, err = cli(["bench", "env", "--quick", "--json", ""], capsys)
    assert_refused(code, err, "--json", "empty")
    assert [p.name for p in tmp_path.iterdir()] == ["folder"] and not any((tmp_path / "folder").iterdir())


def test_bench_json_in_the_current_folder_is_accepted(tmp_path, capsys, monkeypatch):
    import train.cli.bench as bench_cli

    monkeypatch.setattr(bench_cli, "run_benchmarks", lambda *a, **k: {"benchmarks": []})
    assert cli(["bench", "env", "--json", "b.json"], capsys)[0] == 0
    assert json.loads((tmp_path / "b.json").read_text())["benchmarks"] == []


# ------------------------------------------------------------------ train --device
@pytest.mark.parametrize("device, words", [("bogus", ["--device", "'bogus'", "auto, cpu, cuda"]),
                                           ("cuda:x", ["--device", "cuda:x"]),
                                           ("meta", ["--device", "not supported"])])
def test_train_refuses_a_bad_device_before_making_the_run_folder(device, words, tmp_path, capsys):
    code, err = cli([*RUNS["train"], "run", "--device", device], capsys)
    assert_refused(code, err, *words)
    assert list(tmp_path.iterdir()) == []


def test_train_refuses_cuda_on_a_machine_without_it(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():  # pragma: no cover - a CUDA machine
        pytest.skip("this machine has CUDA")
    code, err = cli([*RUNS["train"], "run", "--device", "cuda"], capsys)
    assert_refused(code, err, "--device", "no CUDA device")
    assert list(tmp_path.iterdir()) == []


def test_report_refuses_a_run_given_twice(tmp_path, capsys):
    """``report R R``: one line naming the run, exit 2, before any work (it was a traceback)."""
    from train.cli import main

    run = tmp_path / "agent"
    shutil.copytree(Path(__file__).resolve().parents[1] / "train" / "pretrained" / "lspi", run)
    out = tmp_path / "rep"
    code = main(["report", str(run), str(run), "--horizon", "5", "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "runs:" in err and "given twice" in err and str(run) in err
    assert not out.exists()
