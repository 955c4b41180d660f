# TD3 on EMADegradation-v0, in rl-baselines3-zoo's format: `ema-degradation train --algo td3 --seed S`,
# or the zoo itself: `python -m rl_zoo3.train --algo td3 --env EMADegradation-v0 --gym-packages ema_env
# -conf train/hyperparams/td3.yml`. How these were chosen: docs/learned.md.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  # observations normalised, rewards not: they are scaled by a fixed 0.01 and clipped to +-100
  # instead (train.rl.wrappers.ScaledReward, a wrapper of the vectorised env, below VecNormalize)
  normalize: "dict(norm_obs=True, norm_reward=False)"
  vec_env_wrapper:
    - train.rl.wrappers.ScaledReward:
        scale: 0.01
        clip: 100.0
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    # random initial states (the held-out evaluation episodes start from them too), and winding
    # temperatures up to 15 K above ambient (the paper's 3000-s scenario ends near 10 K)
    initial_state: random
    init_kwargs:
      d: 15.0
  learning_rate: !!float 1e-3
  buffer_size: 200000
  batch_size: 256
  gamma: 0.99
  train_freq: 8
  gradient_steps: 8
  learning_starts: 1000
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[64, 64])"
