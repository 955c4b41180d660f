algo: sac
env_id: EMADegradation-v0
seed: 0
n_timesteps: 100000
n_envs: 1
env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  observation: output
eval_env_kwargs:
  preview_steps: 20
  action_limit: 10.0
  initial_state: random
  init_kwargs:
    d: 15.0
  observation: output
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
  frame_stack: 4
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
name: sac_output_s0
command: ema-degradation train --algo sac --seed 0 --env-kwargs observation:output
  --hyperparams frame_stack:4 --eval-freq 10000 --checkpoint-freq 50000 --threads
  1 -o runs/lqg/sac_output_s0
created: '2026-12-14T00:08:08'
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1607-x86_64-with-glibc2.36
  ema-degradation: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  git_commit: b03d8f41ec1342425003023ca763c72160052526
  git_dirty: true
vecnormalize_sha256: 68bb4a8aeef5162719d82a3661c8a2980823ddb11a8711cccf522c6c7765fe5e
