# SAC on EMADegradation-v0, in rl-baselines3-zoo's format: `ema-degradation train --algo sac --seed S`,
# or the zoo itself: `python -m rl_zoo3.train --algo sac --env EMADegradation-v0 --gym-packages ema_env
# -conf train/hyperparams/sac.yml`. How these were chosen: docs/learned.md.
EMADegradation-v0:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: true
  # 20 steps (0.2 s) of reference preview, as the causal LQT it is compared with; +-10 rad of
  # motor-position command covers every default reference without saturating the exact LQT.
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    # random initial states (the held-out evaluation episodes start from them too), and winding
    # temperatures up to 15 K above ambient (the paper's 3000-s scenario ends near 10 K)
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
