"""What a user sees of the command line, for the tests: run it in-process, and check a refusal."""

from __future__ import annotations

from train.cli import main


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``ema-degradation *argv`` in this process: (exit status, stdout, stderr)."""
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(code: int, err: str, *needles: str) -> None:
    """A user's mistake: exit status 2, one line ``ema-degradation …: error: …`` holding every
    needle, no traceback."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("ema-degradation") and ": error: " in lines[0], err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
