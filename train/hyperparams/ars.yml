# ARS (sb3-contrib, Mania, Guy & Recht 2018) with its static linear policy on EMADegradation-v0
# (rl-baselines3-zoo format; the zoo's Pendulum-v1 settings as the start). `ema-degradation train --algo ars`.
# common_episodes: every candidate of an iteration runs the same episodes (common random numbers;
# best validation cost in the first 1M steps 178k-201k over 3 seeds, against 267k-469k without;
# docs/results.md). `--hyperparams common_episodes:False` gives sb3-contrib's ARS as it is.
# n_envs = 2 n_delta: the 16 candidates of an iteration run as the rows of one env
# (train/rl/batched_ars.py; 17-23x faster than one after the other, `ema-degradation bench ars`),
# hence 2e7 steps. A bias (the observation is normalised, so an affine map is needed to express a
# linear policy of the raw observation) and step and exploration decaying linearly to 0: with
# constant ones the best validation cost was 156k in 13M steps; decaying, 131k at 20M (docs/results.md).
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
