"""Reinforcement learning on ``EMADegradation-v0`` with Stable-Baselines3.

- :mod:`~train.rl.algorithms` — the algorithms by name
- :mod:`~train.rl.hyperparams` — zoo-format hyperparameter files, checked
- :mod:`~train.rl.run_config` — a run's configuration, resolved once and recorded
- :mod:`~train.rl.trainer` — training and resuming in a run folder (checkpoints, validation, lock)
- :mod:`~train.rl.callbacks`, :mod:`~train.rl.wrappers` — the SB3 callback and VecEnv wrapper it uses
- :mod:`~train.rl.agents` — loading trained agents (``load_agent``), checking they fit an env
- :mod:`~train.rl.fast_actor` — a verified numpy copy of an agent's deterministic actor
"""
