"""What a results file records about how it was made: the command as typed, package versions, the
git commit, and paths that mean the same on another machine.

Recorded paths are never absolute paths of the machine that wrote them: a path inside the
repository (or the installed package) is written relative to the repository root
(``train/pretrained/sac``); any other path relative to the folder of the file that records it
(:func:`portable_path`).
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib.metadata as md
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from ema_env.version import project_version

__all__ = ["PROJECT_ROOT", "command_line", "invocation", "portable_path", "project_version", "versions"]

#: The folder that holds the ``train`` package (the repository root in a source checkout).
PROJECT_ROOT = Path(__file__).resolve().parent.parent

#: Distributions whose versions a results file records.
RECORDED_DISTRIBUTIONS = ("ema-degradation", "numpy", "scipy", "torch", "stable-baselines3", "gymnasium")


#: The arguments of the command being run (set by :func:`invocation`); None: ``sys.argv[1:]``.
_ARGV: contextvars.ContextVar[tuple[str, ...] | None] = contextvars.ContextVar("argv", default=None)


@contextlib.contextmanager
def invocation(argv: Sequence[str]) -> Iterator[None]:
    """Within the block, :func:`command_line` records ``argv`` (what ``train.cli.main(argv)`` was
    given, e.g. by a program that calls it in-process) instead of ``sys.argv[1:]``."""
    token = _ARGV.set(tuple(argv))
    try:
        yield
    finally:
        _ARGV.reset(token)


def command_line(argv: Sequence[str] | None = None, program: str = "ema-degradation") -> str:
    """The command as the user typed it: ``program`` and the arguments (default: those given to
    ``train.cli.main``, else ``sys.argv[1:]``), shell-quoted; never the interpreter's or the
    script's absolute path."""
    if argv is None:
        argv = _ARGV.get()
    args = list(sys.argv[1:] if argv is None else argv)
    return shlex.join([program, *args])


def portable_path(path: str | os.PathLike, relative_to: str | os.PathLike | None = None) -> str:
    """``path`` relative to the repository root if it lies inside it, else relative to
    ``relative_to`` (the folder of the file that records it; default the current folder)."""
    p = Path(path).resolve()
    try:
        return p.relative_to(PROJECT_ROOT).as_posix()
    except ValueError:
        base = Path(relative_to).resolve() if relative_to is not None else Path.cwd()
        return Path(os.path.relpath(p, base)).as_posix()


def versions() -> dict[str, Any]:
    """Python, platform, the recorded distributions' versions and the git commit (if any)."""
    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in RECORDED_DISTRIBUTIONS:
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    out["ema-degradation"] = project_version()
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=PROJECT_ROOT,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        out["git_commit"] = commit
        out["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = None
    return out
