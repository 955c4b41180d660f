algo: residual_lspi
env_id: EMADegradation-v0
seed: 3
n_timesteps: 200000
n_envs: 16
env_kwargs:
  preview_steps: 60
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 1000
  thermal_model: abs
eval_env_kwargs:
  preview_steps: 60
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 3000
  thermal_model: abs
hyperparams:
  policy: LinearPolicy
  normalize: false
  base: causal
  residual_scale: 1.0
  gamma: 0.995
  n_steps: 1000
  exploration_std: 0.2
  buffer_size: 200000
  ridge: 1.0e-08
  base_preview_steps: 20
normalize:
  norm_obs: false
  norm_reward: false
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.995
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
hyperparams_file: train/hyperparams/residual_lspi.yml
name: res60_abs_s3
command: ema-degradation train --algo residual_lspi --seed 3 --hyperparams base:causal
  base_preview_steps:20 --env-kwargs thermal_model:abs preview_steps:60 --eval-freq
  16000 --checkpoint-freq 64000 -o res60_abs_s3
created: '2026-12-14T14:54:29'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: 628206ce0322314ed4b2b0cdc7b6ee8ad07f1974
  git_dirty: true
vecnormalize_sha256: 38e7a49307f93f2798c0a7830b149756252945fb7256d8b07ede5da83444d7ad
