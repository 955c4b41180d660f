"""Hyperparameter search spaces of ``ema-degradation tune`` (after rl-baselines3-zoo's
``hyperparams_opt.py``, narrowed to this task's sizes), one per algorithm.

Each entry is ``name -> (kind, values)``: ``"log"`` (low, high) log-uniform real, ``"float"``
(low, high) uniform real, ``"cat"`` a list of choices. ``policy_kwargs`` choices are the zoo's
``dict(...)`` strings. Keys fixed by the user (``--hyperparams``) are not searched.
:func:`sample` draws one configuration from an Optuna trial.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SEARCH_SPACES", "sample"]

_GAMMA = ("cat", [0.95, 0.98, 0.99, 0.995, 0.999])
_OFF_POLICY: dict[str, tuple[str, Any]] = {
    "gamma": _GAMMA,
    "learning_rate": ("log", (1e-5, 1e-2)),
    "batch_size": ("cat", [64, 128, 256, 512]),
    "buffer_size": ("cat", [50_000, 200_000, 1_000_000]),
    "tau": ("cat", [0.005, 0.01, 0.02, 0.05]),
    "train_freq": ("cat", [1, 4, 8, 16]),
    "learning_starts": ("cat", [1000, 5000, 10000]),
    "policy_kwargs": ("cat", ["dict(net_arch=[64, 64])", "dict(net_arch=[256, 256])", "dict(net_arch=[400, 300])"]),
}
_ARS: dict[str, tuple[str, Any]] = {
    "learning_rate": ("log", (1e-3, 1e-1)),
    "n_delta": ("cat", [4, 8, 16, 32]),
    "n_top_fraction": ("cat", [0.25, 0.5, 1.0]),
    "delta_std": ("cat", [0.01, 0.02, 0.05, 0.1, 0.2]),
}

SEARCH_SPACES: dict[str, dict[str, tuple[str, Any]]] = {
    "ppo": {
        "gamma": _GAMMA,
        "learning_rate": ("log", (1e-5, 1e-2)),
        "n_steps": ("cat", [256, 512, 1024, 2048]),
        "batch_size": ("cat", [64, 128, 256]),
        "n_epochs": ("cat", [5, 10, 20]),
        "gae_lambda": ("cat", [0.9, 0.95, 0.98]),
        "clip_range": ("cat", [0.1, 0.2, 0.3]),
        "ent_coef": ("log", (1e-8, 1e-2)),
        "policy_kwargs": ("cat", [
            "dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))",
            "dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.Tanh, "
            "net_arch=dict(pi=[256, 256], vf=[256, 256]))",
        ]),
    },
    "sac": dict(_OFF_POLICY),
    "td3": {**_OFF_POLICY, "noise_std": ("float", (0.01, 0.5))},
    "ars": _ARS,
    "lspi": {
        "gamma": ("cat", [0.95, 0.98, 0.99, 0.995]),
        "exploration_std": ("log", (0.02, 1.0)),
        "n_steps": ("cat", [250, 500, 1000]),
    },
    "lspi_q1": {
        "gamma": ("cat", [0.98, 0.99, 0.995]),
        "exploration_std": ("log", (0.01, 0.2)),  # on the normalised action of a ±50 rad bound
        "n_steps": ("cat", [500, 1000]),
    },
    "residual_lspi": {
        "gamma": ("cat", [0.99, 0.995, 0.998]),
        "exploration_std": ("log", (0.02, 1.0)),
        "n_steps": ("cat", [250, 500, 1000]),
    },
}


def sample(trial: Any, algo: str, fixed: dict[str, Any] | None = None) -> dict[str, Any]:
    """One draw of ``algo``'s search space from the Optuna ``trial`` (keys in ``fixed`` skipped).

    ``ars``'s ``n_top`` is drawn as a fraction of ``n_delta`` (so it never exceeds it) and its
    ``n_envs`` is ``2 · n_delta`` (one row per candidate, :mod:`train.rl.batched_ars`); off-policy
    algorithms take as many gradient steps as env steps per update (``gradient_steps =
    train_freq``, as the zoo), unless ``gradient_steps`` is fixed.
    """
    fixed = fixed or {}
    out: dict[str, Any] = {}
    for name, (kind, values) in SEARCH_SPACES[algo].items():
        target = "n_top" if name == "n_top_fraction" else name
        if target in fixed:
            continue
        if kind == "log":
            v: Any = trial.suggest_float(name, *values, log=True)
        elif kind == "float":
            v = trial.suggest_float(name, *values)
        else:
            v = trial.suggest_categorical(name, values)
        out[name] = v
    if "n_top_fraction" in out:
        n_delta = out.get("n_delta", fixed.get("n_delta", 8))
        out["n_top"] = max(1, int(round(out.pop("n_top_fraction") * n_delta)))
        if "n_envs" not in fixed:  # BatchedARS: one row per candidate
            out["n_envs"] = 2 * n_delta
    if "train_freq" in out and "gradient_steps" not in fixed:
        out["gradient_steps"] = out["train_freq"]  # the zoo's choice: one gradient step per env step
    return out
