# ARS (sb3-contrib, Mania, Guy & Recht 2018) with its static linear policy on EMADegradation-v0
# (rl-baselines3-zoo format; the zoo's Pendulum-v1 settings as the start). `ema-degradation train --algo ars`.
# common_episodes: every candidate of an iteration runs the same episodes (common random numbers;
# best validation cost in the first 1M steps 178k-201k over 3 seeds, against 267k-469k without;
# docs/results.md). `--hyperparams common_episodes:False` gives sb3-contrib's ARS as it is.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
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
  learning_rate: !!float 0.02
  n_delta: 8
  n_top: 4
  delta_std: 0.05
  zero_policy: true
