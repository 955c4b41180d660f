"""The package's version is the project's one version (pyproject.toml)."""

import re
from pathlib import Path

import ema_env


def test_ema_env_version_is_the_pyproject_version():
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8")
    declared = re.search(r'^version\s*=\s*"([^"]+)"', text, re.MULTILINE).group(1)
    assert ema_env.__version__ == declared
