"""Atomic file output: a killed run never leaves a half-written file.

Each writer writes to a temporary file in the target's folder, flushes and fsyncs it, then
``os.replace``-s it over the target (atomic on POSIX file systems).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write_text", "atomic_write_bytes", "atomic_writer", "atomic_save"]


def _default_mode(path: str) -> None:
    """Give the temporary file the mode ``open()`` would (0o666 minus the umask), not mkstemp's 0o600."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Context manager yielding a file object whose content replaces ``path`` on success only."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    _default_mode(tmp)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_writer(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_writer(path, "wb") as fh:
        fh.write(data)


def atomic_save(path: str | os.PathLike, save: Callable[[str], Any], suffix: str = "") -> None:
    """Atomically produce ``path`` with a library saver ``save(tmp_path)`` (e.g. ``fig.savefig``,
    ``model.save``). ``suffix`` is given to the temporary name for savers that dispatch on it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + (suffix or path.suffix), dir=path.parent)
    os.close(fd)
    _default_mode(tmp)
    try:
        save(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
