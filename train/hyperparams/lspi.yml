# Least-squares policy iteration (train/rl/lspi.py): quadratic Q-function fitted by LSTD-Q, affine
# policy a = W x + b on the raw observation (normalize: false; the algorithm scales internally).
# `ema-degradation train --algo lspi`. How these were chosen: docs/learned.md.
# gamma 0.99 rather than the causal LQT's 0.999: at 0.999 the least-squares evaluation of one batch
# does not give a Q-function that is convex in the action. n_steps x n_envs = 16000 transitions per
# policy improvement.
EMADegradation-v0:
  n_envs: 16
  n_timesteps: !!float 2e5
  policy: 'LinearPolicy'
  normalize: false
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  eval_env_kwargs:
    episode_steps: 3000
  gamma: 0.99
  n_steps: 1000
  exploration_std: 0.2
  buffer_size: 200000
  ridge: !!float 1e-8
