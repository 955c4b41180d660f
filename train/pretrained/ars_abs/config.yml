algo: ars
env_id: EMADegradation-v0
seed: 3
n_timesteps: 20000000
n_envs: 16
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
  policy: LinearPolicy
  policy_kwargs: dict(with_bias=True)
  common_episodes: true
  normalize: dict(norm_obs=True, norm_reward=False)
  learning_rate: lin_0.02
  n_delta: 8
  n_top: 4
  delta_std: lin_0.05
  zero_policy: true
normalize:
  norm_obs: true
  norm_reward: false
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.99
  epsilon: 1.0e-08
eval:
  freq: 500000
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
checkpoint_freq: 2000000
keep_checkpoints: 0
hyperparams_file: train/hyperparams/ars.yml
name: ars_thermal_model=abs_s3
command: ema-degradation train --algo ars --seed 3 --threads 1 --env-kwargs 'thermal_model:'"'"'abs'"'"''
  --eval-freq 500000 --checkpoint-freq 2000000 -o sb3_ars/runs/ars_thermal_model=abs_s3
created: '2026-12-14T14:24:44'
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
  git_dirty: false
vecnormalize_sha256: 69adccf283704aef928f03922db33b7982b9588184ef4703b47df78532383d3b
