"""Files: atomic writes, the one JSON converter, output folders that are either complete or absent,
and the lock that keeps two trainings out of one run folder.

- Atomic files: each writer writes to a temporary file in the target's folder, flushes and fsyncs
  it, then ``os.replace``-s it over the target (atomic on POSIX file systems), so a killed run
  never leaves a half-written file. The temporary file is created with ``open()``'s mode (0o666
  minus the process umask, applied by the kernel), so the result has the mode a plain ``open``
  would give.
- :func:`to_jsonable`: numpy scalars and arrays, tuples, paths and non-finite floats into JSON.
- :func:`check_output_dir`: an output folder is checked (and created) before any work is done.
- :class:`StagedDir`: a result folder is written under a temporary sibling and renamed into place
  at the end, so a folder with the final name is always complete (a killed command leaves only a
  hidden ``.<name>.partial-…`` sibling, removed by the next run).
- :class:`RunLock`: an exclusive ``flock`` on ``<run>/.lock``, held for the life of a training;
  the kernel releases it when the process ends, even after ``kill -9``, so a stale lock file never
  blocks a new run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import shutil
import socket
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from .errors import UsageError

__all__ = [
    "atomic_writer",
    "atomic_write_text",
    "atomic_save",
    "to_jsonable",
    "write_json",
    "read_yaml",
    "check_output_dir",
    "StagedDir",
    "RunLock",
    "RunLocked",
    "OutputError",
]


class OutputError(UsageError):
    """An output path that cannot be used (the message names it and why)."""


def _temporary(path: Path, suffix: str = "") -> tuple[int, str]:
    """A new file next to ``path`` created with mode 0o666 (the kernel applies the umask)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp{suffix}"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), str(tmp)
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue
    raise FileExistsError(f"cannot create a temporary file next to {path}")  # pragma: no cover


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Context manager yielding a file object whose content replaces ``path`` on success only."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temporary(path)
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


def atomic_save(path: str | os.PathLike, save: Callable[[str], Any], suffix: str = "") -> None:
    """Atomically produce ``path`` with a library saver ``save(tmp_path)`` (e.g. ``fig.savefig``,
    ``model.save``). ``suffix`` is given to the temporary name for savers that dispatch on it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temporary(path, suffix or path.suffix)
    os.close(fd)
    try:
        save(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def to_jsonable(obj: Any) -> Any:
    """A JSON-safe copy: numpy scalars/arrays → Python numbers/lists, tuples → lists, paths →
    strings, non-finite floats → ``"nan"``/``"inf"``/``"-inf"`` (JSON has no such numbers), dict
    keys → strings."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return str(obj)


def write_json(path: str | os.PathLike, obj: Any, indent: int = 1) -> None:
    """``obj`` (through :func:`to_jsonable`) as JSON, atomically."""
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=indent) + "\n")


def read_yaml(path: str | os.PathLike, what: str = "file") -> Any:
    """The content of the YAML file ``path`` (``yaml.safe_load``).

    Raises:
        UsageError: naming ``what`` and the path, when it cannot be read, is not text or not YAML.
    """
    import yaml

    path = Path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except OSError as exc:
        raise UsageError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise UsageError(f"{what} {path} is not a text (YAML) file") from None
    except yaml.YAMLError as exc:
        raise UsageError(f"{what} {path} is not valid YAML: {' '.join(str(exc).split())}") from None


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Create ``path`` if needed and check that files can be written in it, before any work.

    Raises:
        OutputError: naming ``flag`` and the path when it is a file, cannot be created or is not
            writable.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{flag}: {p} exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = _temporary(p / "probe")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{flag}: cannot write in {p} ({exc.strerror or exc})") from None
    return p


class StagedDir:
    """A result folder written under a temporary sibling and moved into place by :meth:`commit`.

    ``with StagedDir(out) as stage: …write into stage.path…; stage.commit()`` — on success the old
    ``out`` (if any) is replaced as a whole; on failure (or without ``commit``) the sibling is
    removed and ``out`` is untouched. Stale siblings of killed runs are removed on entry.
    """

    def __init__(self, final: str | os.PathLike, flag: str = "--out") -> None:
        self.final = Path(final)
        self.flag = flag
        self.path = self.final.parent / f".{self.final.name}.partial-{uuid.uuid4().hex[:8]}"
        self.committed = False

    def __enter__(self) -> StagedDir:
        if self.final.exists() and not self.final.is_dir():
            raise OutputError(f"{self.flag}: {self.final} exists and is not a folder")
        check_output_dir(self.final.parent, self.flag)
        for stale in self.final.parent.glob(f".{self.final.name}.partial-*"):
            if stale.is_dir() and not _in_use(stale):
                shutil.rmtree(stale, ignore_errors=True)
        try:
            self.path.mkdir()
            (self.path / ".owner").write_text(f"{socket.gethostname()} {os.getpid()}\n")
        except OSError as exc:
            raise OutputError(f"{self.flag}: cannot write next to {self.final} ({exc.strerror or exc})") from None
        return self

    def commit(self) -> Path:
        """Move the finished folder into place (replacing an older one) and return its path."""
        (self.path / ".owner").unlink(missing_ok=True)
        old = None
        if self.final.exists():
            old = self.final.parent / f".{self.final.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(self.final, old)
        os.replace(self.path, self.final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self.committed = True
        return self.final

    def __exit__(self, *exc: Any) -> None:
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)


def _in_use(folder: Path) -> bool:
    """Whether the process that staged ``folder`` (its ``.owner`` file) is still running here."""
    try:
        host, pid = (folder / ".owner").read_text().split()
        if host != socket.gethostname():
            return True  # another machine's: leave it
        os.kill(int(pid), 0)
        return True
    except (OSError, ValueError):
        return False


class RunLocked(UsageError):
    """The run folder is locked by another process (the message names the folder and the holder)."""


class RunLock:
    """Exclusive lock on a run folder for the life of a training (module docstring).

    ``with RunLock(run_dir): …`` raises :class:`RunLocked` at once if another process holds it.
    """

    NAME = ".lock"

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self._fh: IO | None = None

    def acquire(self) -> RunLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        fh = open(self.folder / self.NAME, "a+", encoding="utf-8")  # noqa: SIM115 - held until release
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise RunLocked(
                f"{self.folder} is in use by another training ({holder}); wait for it to finish or choose "
                "another --output"
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        fh.flush()
        self._fh = fh
        return self

    def release(self) -> None:
        if self._fh is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()
