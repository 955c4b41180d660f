algo: sac
env_id: EMADegradation-v0
seed: 2
n_timesteps: 100000
n_envs: 1
env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
eval_env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
hyperparams:
  policy: MlpPolicy
  normalize: true
  learning_rate: 0.00073
  buffer_size: 200000
  batch_size: 256
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  learning_starts: 5000
  ent_coef: auto
  policy_kwargs: dict(net_arch=[64, 64])
normalize:
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.99
  epsilon: 1.0e-08
eval:
  freq: 10000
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
checkpoint_freq: 50000
keep_checkpoints: 0
hyperparams_file: train/hyperparams/sac.yml
name: sac_linear_s2
command: ema-degradation train --algo sac --seed 2 --eval-freq 10000 --checkpoint-freq
  50000 --threads 1 -o runs/final2/sac_linear_s2
created: '2026-12-13T14:25:37'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: 34060944078968192a1acc3ffb6f3dc9ab697ac8
  git_dirty: false
vecnormalize_sha256: d47e5e4ae0fb982dbb952c752091c77dd038dfada081f8200c2f6c0176af3315
