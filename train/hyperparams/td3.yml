# TD3 on EMADegradation-v0 (rl-baselines3-zoo format). How these were chosen: docs/results.md
# (tuning log) and docs/rl_tuning.md. Shipped agent: `ema-degradation train --algo td3 --seed S`.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  # TD3 diverged with normalised rewards (J ~ 1.2e6); a fixed reward scale works better.
  normalize: "dict(norm_obs=True, norm_reward=False)"
  reward_scale: 0.01
  reward_clip: 100.0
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
