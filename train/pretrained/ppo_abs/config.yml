algo: ppo
env_id: EMADegradation-v0
seed: 4
n_timesteps: 2000000
n_envs: 8
env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 1000
  thermal_model: abs
eval_env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 3000
  thermal_model: abs
hyperparams:
  policy: MlpPolicy
  normalize: true
  n_steps: 1024
  batch_size: 256
  gamma: 0.99
  gae_lambda: 0.95
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: lin_3e-4
  clip_range: 0.2
  policy_kwargs: dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.Tanh,
    net_arch=dict(pi=[64, 64], vf=[64, 64]))
normalize:
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.99
  epsilon: 1.0e-08
eval:
  freq: 100000
  episodes: 10
  seed: 20000
test:
  seeds:
  - 10000
  - 10001
  - 10002
  - 10003
  - 10004
  - 10005
  - 10006
  - 10007
  - 10008
  - 10009
checkpoint_freq: 500000
keep_checkpoints: 0
hyperparams_file: train/hyperparams/ppo.yml
name: ppo_thermal_model=abs_s4
command: ema-degradation train --algo ppo --seed 4 --threads 1 --env-kwargs 'thermal_model:'"'"'abs'"'"''
  --eval-freq 100000 --checkpoint-freq 500000 -o sb3_ppo/runs/ppo_thermal_model=abs_s4
created: '2026-12-14T12:15:27'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: 557514e3650ba9080a037ae99f0c3a8d08ad58d2
  git_dirty: true
vecnormalize_sha256: 99bcd4f928e07690105910f372714d357de4bb0cb8f113d32e5fdce3cc031aa5
