# TD3 on EMADegradation-v0 (rl-baselines3-zoo format). See docs/rl_tuning.md for how these were chosen.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: true
  learning_rate: !!float 1e-3
  buffer_size: 200000
  batch_size: 256
  gamma: 0.99
  train_freq: 8
  gradient_steps: 8
  learning_starts: 5000
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"
