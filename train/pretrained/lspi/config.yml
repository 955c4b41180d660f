algo: lspi
env_id: EMADegradation-v0
seed: 0
n_timesteps: 200000
n_envs: 16
env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 1000
  thermal_model: linear
eval_env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 3000
  thermal_model: linear
hyperparams:
  policy: LinearPolicy
  normalize: false
  gamma: 0.99
  n_steps: 1000
  exploration_std: 0.2
  buffer_size: 200000
  ridge: 1.0e-08
normalize:
  norm_obs: false
  norm_reward: false
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.99
  epsilon: 1.0e-08
eval:
  freq: 16000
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
checkpoint_freq: 64000
keep_checkpoints: 0
hyperparams_file: train/hyperparams/lspi.yml
name: lspi_linear_s0
command: ema-degradation train --algo lspi --seed 0 --threads 1 --env-kwargs thermal_model:linear
  --eval-freq 16000 --checkpoint-freq 64000 --verbose 0 -o lspi_linear_s0
created: '2026-12-14T06:10:02'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: 1b31c7dc8174ff5925818106fc50d8908e62fcdf
  git_dirty: false
vecnormalize_sha256: 38e7a49307f93f2798c0a7830b149756252945fb7256d8b07ede5da83444d7ad
