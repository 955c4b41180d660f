"""The version of ema-degradation, the one number of ``pyproject.toml``."""

from __future__ import annotations

import importlib.metadata as md
import re
from pathlib import Path

__all__ = ["project_version"]

_PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def project_version() -> str:
    """``pyproject.toml``'s version in a source checkout (an editable install's metadata keeps the
    version it was installed with), else the installed distribution's, else ``"unknown"``."""
    if _PYPROJECT.is_file():
        match = re.search(r'^version\s*=\s*"([^"]+)"', _PYPROJECT.read_text(encoding="utf-8"), re.MULTILINE)
        if match:
            return match.group(1)
    try:
        return md.version("ema-degradation")
    except md.PackageNotFoundError:
        return "unknown"
