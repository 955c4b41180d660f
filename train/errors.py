"""The error a user's mistake raises in ``train``: a bad flag, file or folder.

:class:`UsageError` is a ``ValueError`` (library callers catch it as one). The command line prints
it as one line, ``ema-degradation <subcommand>: error: <message>``, and exits with status 2; any
other exception is a bug and keeps its traceback (:mod:`train.cli`). :func:`user_input` turns the
``ValueError``/``TypeError`` of a validator (``ema_env.make_config``, a YAML parser…) into a
``UsageError`` that names the flag or file the value came from.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["UsageError", "user_input"]


class UsageError(ValueError):
    """A bad flag, value, file or folder given by the user (the message says what is accepted)."""


@contextlib.contextmanager
def user_input(source: str, errors: tuple[type[BaseException], ...] = (ValueError, TypeError)) -> Iterator[None]:
    """Re-raise ``errors`` (and any :class:`UsageError`) raised inside the block as a
    :class:`UsageError` whose message starts with ``source`` (e.g. ``"--env-kwargs"``)."""
    try:
        yield
    except errors as exc:
        msg = str(exc)
        raise UsageError(msg if msg.startswith(source) else f"{source}: {msg}") from None
