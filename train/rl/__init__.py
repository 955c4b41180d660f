"""Reinforcement learning on ``EMADegradation-v0`` with Stable-Baselines3.

- :mod:`~train.rl.algorithms` — the algorithms by name
- :mod:`~train.rl.hyperparams` — zoo-format hyperparameter files, checked
- :mod:`~train.rl.run_config` — a run's configuration, resolved once and recorded
- :mod:`~train.rl.trainer` — training and resuming in a run folder (checkpoints, validation, lock)
- :mod:`~train.rl.callbacks`, :mod:`~train.rl.wrappers` — the SB3 callbacks and VecEnv wrappers it uses
- :mod:`~train.rl.residual` — residual RL over a base controller
- :mod:`~train.rl.batched_ars` — ARS with an iteration's candidates in the rows of one env
- :mod:`~train.rl.lspi` — least-squares policy iteration (model-free LQ control from data)
- :mod:`~train.rl.search_space` — what ``tune`` searches, per algorithm
- :mod:`~train.rl.agents` — loading trained agents (``load_agent``), checking they fit an env
- :mod:`~train.rl.fast_actor` — a verified numpy copy of an agent's deterministic actor
"""
