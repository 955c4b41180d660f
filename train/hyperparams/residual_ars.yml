# Residual ARS on top of the causal LQT (train/rl/residual.py): a static linear policy (sb3-contrib
# ARS, zero at the start, i.e. the base controller) whose action is added, times residual_scale, to
# the base controller's; common_episodes: every candidate of an iteration runs the same episodes
# (common random numbers), so the finite differences measure the perturbation, not the episodes.
# `ema-degradation train --algo residual_ars [--hyperparams base:mpc]`. ARS settings of ars.yml
# with a smaller exploration (delta_std) and step, as the base is already near the optimum;
# n_envs = 2 n_delta: one candidate per row (train/rl/batched_ars.py).
EMADegradation-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  base: causal
  residual_scale: 0.2
  common_episodes: true
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  eval_env_kwargs:
    episode_steps: 3000
  learning_rate: !!float 0.01
  n_delta: 8
  n_top: 4
  delta_std: 0.02
  zero_policy: true
