"""Training settings for tests: the shipped hyperparameter files without their env kwargs."""

from __future__ import annotations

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
    path = Path(folder) / f"{algo}_fast.yml"
    path.write_text(yaml.safe_dump(data))
    return path
