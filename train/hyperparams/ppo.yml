# PPO on EMADegradation-v0, in rl-baselines3-zoo's format: `ema-degradation train --algo ppo --seed S`,
# or the zoo itself: `python -m rl_zoo3.train --algo ppo --env EMADegradation-v0 --gym-packages ema_env
# -conf train/hyperparams/ppo.yml`. How these were chosen: docs/learned.md.
EMADegradation-v0:
  n_envs: 8
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  normalize: true
  # 20 steps (0.2 s) of reference preview, as the causal LQT it is compared with; +-10 rad of
  # motor-position command. Training episodes of 10 s (more resets, more reference levels per
  # sample).
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    # random initial states (the held-out evaluation episodes start from them too), and winding
    # temperatures up to 15 K above ambient (the paper's 3000-s scenario ends near 10 K)
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  n_steps: 1024
  batch_size: 256
  gamma: 0.99
  gae_lambda: 0.95
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: lin_3e-4
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
# Settings of `ema-degradation train` that the zoo does not read (it reads only the entry named by
# the env id): validation during training on the default 30-s episodes.
ema-degradation:
  eval_env_kwargs:
    episode_steps: 3000
