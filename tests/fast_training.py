"""Training settings for tests: the shipped hyperparameter files without their env kwargs, and
the CLI run in-process (no fixture needed)."""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import yaml

from train.rl.hyperparams import HYPERPARAMS_DIR

ENV_ID = "EMADegradation-v0"


def fast_hyperparams_file(algo: str, folder: Path) -> Path:
    """The shipped YAML entry of ``algo`` without its env kwargs (the tests choose their own env),
    written as ``<folder>/<algo>_fast.yml``."""
    data = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    for key in ("env_kwargs", "eval_env_kwargs"):
        data[ENV_ID].pop(key, None)
        (data.get("ema-degradation") or {}).pop(key, None)  # the project's own entry
    path = Path(folder) / f"{algo}_fast.yml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_in_process(*args: str) -> tuple[int, str, str]:
    """``ema-degradation *args`` in this process, as the console script runs it (``sys.argv`` set
    for the provenance the commands record, then ``train.cli.main()``): exit status, stdout, stderr."""
    from train.cli import main

    out, err, argv = io.StringIO(), io.StringIO(), sys.argv
    sys.argv = ["ema-degradation", *map(str, args)]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main()
    finally:
        sys.argv = argv
    return code, out.getvalue(), err.getvalue()
