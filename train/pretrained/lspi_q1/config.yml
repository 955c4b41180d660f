algo: lspi_q1
env_id: EMADegradation-v0
seed: 0
n_timesteps: 160000
n_envs: 16
env_kwargs:
  q1_range:
  - 100.0
  - 1000000000.0
  preview_steps: 60
  action_limit: 50.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 1000
eval_env_kwargs:
  q1_range:
  - 100.0
  - 1000000000.0
  preview_steps: 60
  action_limit: 50.0
  initial_state: random
  init_kwargs:
    d: 15.0
  episode_steps: 3000
hyperparams:
  policy: ScheduledLinearPolicy
  normalize: false
  q1_nodes:
  - 2.0
  - 3.0
  - 4.0
  - 5.0
  - 6.0
  - 7.0
  - 8.0
  - 9.0
  gamma: 0.99
  n_steps: 1000
  exploration_std: 0.04
  buffer_size: 64000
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
checkpoint_freq: 32000
keep_checkpoints: 0
hyperparams_file: train/hyperparams/lspi_q1.yml
name: lspi_q1_s0
command: ema-degradation train --algo lspi_q1 --seed 0 --eval-freq 16000 --checkpoint-freq
  32000 -o lspi_q1_s0
created: '2026-12-14T11:02:32'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: 9974793a175d84b192d30de6a38c9e67c0251ec8
  git_dirty: false
vecnormalize_sha256: 38e7a49307f93f2798c0a7830b149756252945fb7256d8b07ede5da83444d7ad
