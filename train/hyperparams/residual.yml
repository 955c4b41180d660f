# Residual SAC on top of the causal LQT (train/rl/residual.py): the env's action is
# clip(a_base + residual_scale * a_residual); the base action is in the observation; zero_init:
# the actor's output layer starts at zero (the untrained agent is the base controller).
# `ema-degradation train --algo residual [--hyperparams base:mpc]`. SAC settings of sac.yml.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: true
  base: causal
  residual_scale: 0.2
  zero_init: true
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    initial_state: random
    init_kwargs:
      d: 15.0
  learning_rate: !!float 7.3e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  learning_starts: 5000
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[64, 64])"
