"""train/io.py: atomic writers leave either the old file or the complete new one, with the mode
``open()`` gives (0o666 minus the umask), checked with ``os.stat``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from train.io import atomic_save, atomic_write_text


def _umask() -> int:
    um = os.umask(0)
    os.umask(um)
    return um


def test_modes_follow_the_umask(tmp_path):
    atomic_write_text(tmp_path / "a.txt", "x")
    atomic_save(tmp_path / "b.txt", lambda p: Path(p).write_text("y"))
    expected = 0o666 & ~_umask()
    for name in ("a.txt", "b.txt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == expected
    assert (tmp_path / "a.txt").read_text() == "x" and (tmp_path / "b.txt").read_text() == "y"


def test_failed_save_keeps_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "c.txt"
    atomic_write_text(target, "old")

    def broken(p: str) -> None:
        Path(p).write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_save(target, broken)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.txt"]
