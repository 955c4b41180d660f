"""Evaluation, training and the command line of EMADegradation.

- :mod:`train.evaluation` — the scenario suite, the one rollout engine, metrics, result files, plots
- :mod:`train.rl` — Stable-Baselines3 training (hyperparameters, trainer, agents)
- :mod:`train.compare` — the main job: every policy side by side on the suite
- :mod:`train.reproduce` — the paper's Fig. 2 and Fig. 3 and a check of its claims
- :mod:`train.report` — RL results across seeds (IQM, bootstrap intervals)
- :mod:`train.bench` — performance benchmarks
- :mod:`train.cli` — the ``ema-degradation`` command line (subcommands and the error boundary)
- :mod:`train.io`, :mod:`train.provenance`, :mod:`train.errors` — files, what results record, user errors
"""
