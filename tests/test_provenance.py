"""What a results file records about the command that made it."""

from __future__ import annotations

import json
import sys

from train.cli import main
from train.provenance import command_line, invocation


def test_in_process_call_records_its_own_arguments(tmp_path, monkeypatch, capsys):
    """``main(argv)`` records ``argv``, not the host program's ``sys.argv`` (here pytest's)."""
    monkeypatch.setattr(sys, "argv", ["pytest", "-q", "--unrelated"])
    out = tmp_path / "ev"
    argv = ["evaluate", "--policy", "zero", "--scenarios", "heldout_sine_00", "--horizon", "5", "--no-progress",
            "-o", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    recorded = json.loads((out / "results.json").read_text())["command"]
    assert recorded == "ema-degradation " + " ".join(argv)


def test_command_line_outside_main_reads_sys_argv(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["ema-degradation", "compare", "--quick"])
    assert command_line() == "ema-degradation compare --quick"
    with invocation(["pareto", "-o", "a b"]):
        assert command_line() == "ema-degradation pareto -o 'a b'"
    assert command_line() == "ema-degradation compare --quick"


def test_results_record_the_version(tmp_path, capsys):
    """``results.json`` records the project's version, as ``pyproject.toml`` states it."""
    import re
    from pathlib import Path

    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    version = re.search(r'^version\s*=\s*"([^"]+)"', pyproject, re.MULTILINE).group(1)
    out = tmp_path / "ev"
    assert main(["evaluate", "--policy", "zero", "--scenarios", "heldout_sine_00", "--horizon", "5",
                 "--no-progress", "-o", str(out)]) == 0, capsys.readouterr().err
    assert json.loads((out / "results.json").read_text())["version"] == version
