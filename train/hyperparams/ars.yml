# ARS (sb3-contrib; Mania, Guy & Recht 2018) with its static linear policy on EMADegradation-v0, in
# rl-baselines3-zoo's format (the zoo's Pendulum-v1 settings as the start): `ema-degradation train
# --algo ars`. How these were chosen: docs/learned.md.
# common_episodes: every candidate of an iteration runs the same episodes (common random numbers),
# so the finite differences measure the perturbation rather than the episodes;
# `--hyperparams common_episodes:False` gives sb3-contrib's ARS as it is.
# n_envs = 2 n_delta: the 16 candidates of an iteration run as the rows of one env
# (train/rl/batched_ars.py; `ema-degradation bench ars` measures the speed-up), hence 2e7 steps.
# with_bias: the observation is normalised, so an affine map is needed to express a linear policy
# of the raw observation. Step size and exploration decay linearly to 0 (lin_).
EMADegradation-v0:
  n_envs: 16
  n_timesteps: !!float 2e7
  policy: 'LinearPolicy'
  policy_kwargs: "dict(with_bias=True)"
  common_episodes: true
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  eval_env_kwargs:
    episode_steps: 3000
  learning_rate: lin_0.02
  n_delta: 8
  n_top: 4
  delta_std: lin_0.05
  zero_policy: true
