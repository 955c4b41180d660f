"""Files: atomic writes, the one JSON converter, output folders that are either complete or absent,
and the lock that keeps two trainings out of one run folder.

- Atomic files: each writer writes to a temporary file in the target's folder, flushes and fsyncs
  it, then ``os.replace``-s it over the target (atomic on POSIX file systems), so a killed run
  never leaves a half-written file. The temporary file is created with ``open()``'s mode (0o666
  minus the process umask, applied by the kernel), so the result has the mode a plain ``open``
  would give.
- :func:`to_jsonable`: numpy scalars and arrays, tuples, paths and non-finite floats into JSON.
- :func:`check_output_path`: the checks every output path gets before any work: not empty, not
  ``.``/``..``, not the root, the current folder or one of its ancestors, no name longer than the
  file system allows, no dangling symlink, not an existing file, not an input of the command (nor
  inside one, nor containing one). :func:`check_output_dir` (a folder, created) and
  :func:`check_output_file` (a file such as ``bench --json``) apply them.
- :class:`StagedDir`: a result folder is written under a temporary sibling and renamed into place
  at the end, so a folder with the final name is always complete (a killed command leaves only a
  hidden ``.<name>.partial-…`` sibling, removed by the next run). Every such folder holds a marker
  file, :data:`MARKER`, naming the command that wrote it and its files; an existing folder is
  replaced only if it is empty or is an earlier output of the same command holding nothing else,
  and this is checked on entry, before any work. Nothing else is ever removed.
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
from collections.abc import Callable, Iterable, Iterator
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
    "check_output_path",
    "check_output_dir",
    "check_output_file",
    "MARKER",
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


#: The marker file of every :class:`StagedDir` output: ``{"written_by": "ema-degradation <command>",
#: "format": 1, "files": [...]}`` (the folder's entries, relative paths, that the command wrote).
MARKER = ".ema-degradation-output.json"
MARKER_FORMAT = 1
#: Characters the staged and set-aside siblings add to a folder's name (``.<name>.partial-12345678``).
_SIBLING_EXTRA = len("..partial-12345678")


def _name_max(path: Path) -> int:
    """The longest file name (bytes) the file system of ``path``'s nearest existing ancestor allows."""
    for folder in [path, *path.parents]:
        if folder.is_dir():
            try:
                return int(os.pathconf(folder, "PC_NAME_MAX"))
            except (OSError, ValueError):  # pragma: no cover - no pathconf
                return 255
    return 255  # pragma: no cover


def _encloses(outer: Path, inner: Path) -> bool:
    return outer == inner or outer in inner.parents


def check_output_path(path: str | os.PathLike, flag: str = "--out", *, inputs: Iterable[str | os.PathLike] = (),
                      kind: str = "folder", extra: int = 0) -> Path:
    """Refuse an output path that cannot be right, before any work; nothing is created.

    Refused: an empty path; a path whose last component is ``.`` or ``..`` (or that is ``/``); one
    that resolves to the root, the current folder or an ancestor of it; a component longer than the
    file system allows (``extra``: characters the caller adds to the last one); a dangling symlink;
    an existing file where a folder is wanted (``kind="folder"``) or a folder where a file is wanted
    (``kind="file"``); a path that is one of ``inputs``, inside one or contains one.

    Returns:
        The path as given (a :class:`~pathlib.Path`).

    Raises:
        OutputError: naming ``flag``, the path and why.
    """
    text = os.fspath(path)
    if text == "":
        raise OutputError(f"{flag}: an empty path; give a {kind} name")
    parts = [c for c in text.split(os.sep) if c]
    if not parts:
        raise OutputError(f"{flag}: {text} is the root folder; give a {kind} of its own")
    p = Path(text)
    resolved = p.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        what = "the current folder" if resolved == cwd else "an ancestor of the current folder"
        raise OutputError(f"{flag}: {text} is {what}; give a {kind} of its own")
    if parts[-1] in (".", ".."):
        raise OutputError(f"{flag}: {text} ends in '{parts[-1]}'; give a {kind} by its own name")
    limit = _name_max(resolved.parent)
    for i, part in enumerate(parts):
        allowed = limit - (extra if i == len(parts) - 1 else 0)
        if part not in (".", "..") and len(part.encode()) > allowed:
            raise OutputError(f"{flag}: a name in {text[:60]}… is {len(part.encode())} bytes long; the file system "
                              f"allows {allowed}")
    if p.is_symlink() and not p.exists():
        raise OutputError(f"{flag}: {text} is a symlink to {os.readlink(p)}, which does not exist")
    if kind == "folder" and p.exists() and not p.is_dir():
        raise OutputError(f"{flag}: {text} exists and is not a folder")
    if kind == "file" and p.is_dir():
        raise OutputError(f"{flag}: {text} is a folder; give a file name")
    for given in inputs:
        inp = Path(given).resolve()
        if _encloses(resolved, inp) or _encloses(inp, resolved):
            how = "is" if resolved == inp else ("contains" if resolved in inp.parents else "is inside")
            raise OutputError(f"{flag}: {text} {how} the input {os.fspath(given)}; write the output to another "
                              "folder")
    return p


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Check ``path`` (:func:`check_output_path`), create it if needed and check that files can be
    written in it, before any work.

    Raises:
        OutputError: naming ``flag`` and the path when it is refused by :func:`check_output_path`,
            cannot be created or is not writable.
    """
    return _writable(check_output_path(path, flag), flag)


def _writable(p: Path, flag: str) -> Path:
    """Create the folder ``p`` if needed and check that a file can be created in it."""
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = _temporary(p / "probe")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{flag}: cannot write in {p} ({exc.strerror or exc})") from None
    return p


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """Check the output file ``path`` (:func:`check_output_path`, ``kind="file"``), create its
    folder if needed and check that files can be written there, before any work.

    Raises:
        OutputError: naming ``flag`` and the path when it is refused, or its folder cannot be
            created or written.
    """
    p = check_output_path(path, flag, kind="file", extra=len("..123456789012.tmp"))
    _writable(p.parent, flag)
    return p


def _entries(folder: Path) -> set[str]:
    """Every file, folder and link under ``folder`` (relative POSIX paths; links not followed)."""
    found: set[str] = set()
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        found.update((rel / name).as_posix() for name in [*dirs, *files])
    return found


def _read_marker(folder: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("written_by"), str) \
            or not isinstance(data.get("files"), list):
        return None
    return data


class StagedDir:
    """A result folder written under a temporary sibling and moved into place by :meth:`commit`.

    ``with StagedDir(out, "--out", command="compare") as stage: …write into stage.path…;
    stage.commit()`` — on success the old ``out`` (if any) is replaced as a whole; on failure (or
    without ``commit``) the sibling is removed and ``out`` is untouched. Stale siblings of killed
    runs are removed on entry.

    What may be replaced: ``commit`` writes :data:`MARKER` (``written_by``: ``"ema-degradation
    <command>"``, the files written). An existing ``out`` is replaced only if it is empty, or holds
    the marker of the same ``command`` and no entry the marker does not list (``legacy``: names of
    files an unmarked folder of this command may hold, for folders written before the marker
    existed). Anything else is refused on entry, before any work; nothing the program did not
    write is removed. ``inputs``: the folders the command reads; ``out`` may not be one of them,
    inside one or contain one.

    Symlinks: an ``out`` that is a symlink to a folder is followed: the new folder is staged next to
    the link's target and replaces the target (under the same rule), the link itself is left as it
    is and points to the new output. A dangling symlink is refused.
    """

    def __init__(self, final: str | os.PathLike, flag: str = "--out", *, command: str,
                 inputs: Iterable[str | os.PathLike] = (), legacy: Iterable[str] = ()) -> None:
        self.given = final
        self.final = Path(final)
        self.flag = flag
        self.command = command
        self.written_by = f"ema-degradation {command}"
        self.inputs = list(inputs)
        self.legacy = frozenset(legacy)
        self.path = self.final.parent / f".{self.final.name}.partial-{uuid.uuid4().hex[:8]}"
        self.committed = False

    def __enter__(self) -> StagedDir:
        check_output_path(self.given, self.flag, inputs=self.inputs, extra=_SIBLING_EXTRA)
        if self.final.is_symlink():  # a link to a folder: the output replaces the target, not the link
            self.final = self.final.resolve()
            self.path = self.final.parent / f".{self.final.name}.partial-{uuid.uuid4().hex[:8]}"
        self._check_replaceable(self.final)
        _writable(self.final.parent, self.flag)
        for stale in self.final.parent.glob(f".{self.final.name}.partial-*"):
            if stale.is_dir() and (stale / ".owner").is_file() and not _in_use(stale):
                shutil.rmtree(stale, ignore_errors=True)
        try:
            self.path.mkdir()
            (self.path / ".owner").write_text(f"{socket.gethostname()} {os.getpid()}\n")
        except OSError as exc:
            raise OutputError(f"{self.flag}: cannot write next to {self.final} ({exc.strerror or exc})") from None
        return self

    def _refusal(self, folder: Path) -> str | None:
        """Why ``folder`` (an existing folder) may not be replaced, or None if it may."""
        try:
            found = _entries(folder)
        except OSError as exc:  # pragma: no cover - unreadable
            return f"cannot be read ({exc.strerror or exc})"
        if not found:
            return None
        marker = _read_marker(folder)
        if marker is None:
            if (folder / MARKER).exists():
                return f"holds an unreadable {MARKER}"
            if found <= self.legacy:
                return None
            return f"holds files not written by {self.written_by}"
        if marker["written_by"] != self.written_by:
            return f"holds the output of {marker['written_by']}, not of {self.written_by}"
        foreign = sorted(found - {MARKER, *map(str, marker["files"])})
        if foreign:
            shown = ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
            return f"holds files not written by {self.written_by} ({shown})"
        return None

    def _check_replaceable(self, folder: Path) -> None:
        if not folder.exists():
            return
        if not folder.is_dir():
            raise OutputError(f"{self.flag}: {folder} exists and is not a folder")
        why = self._refusal(folder)
        if why is not None:
            raise OutputError(f"{self.flag}: {folder} {why}; choose another {self.flag} or remove it")

    def commit(self) -> Path:
        """Write the marker, move the finished folder into place (replacing an earlier output of
        the same command) and return its path.

        Raises:
            OutputError: ``final`` was changed since entry so that it may no longer be replaced
                (the finished folder is then left where it is, under its hidden name).
        """
        (self.path / ".owner").unlink(missing_ok=True)
        files = sorted(_entries(self.path) - {MARKER})
        write_json(self.path / MARKER, {"written_by": self.written_by, "format": MARKER_FORMAT, "files": files})
        old = None
        if self.final.exists():
            old = self.final.parent / f".{self.final.name}.old-{uuid.uuid4().hex[:8]}"
            try:
                self._check_replaceable(self.final)
            except OutputError as exc:
                self.committed = True  # keep the finished work
                raise OutputError(f"{exc} (this run's output is in {self.path})") from None
            os.replace(self.final, old)
            why = self._refusal(old)  # files added between the check and the move: put it back
            if why is not None:
                os.replace(old, self.final)
                self.committed = True
                raise OutputError(f"{self.flag}: {self.final} {why}; choose another {self.flag} or remove it "
                                  f"(this run's output is in {self.path})")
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
