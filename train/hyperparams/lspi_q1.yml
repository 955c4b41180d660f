# Gain-scheduled least-squares policy iteration (train/rl/scheduled_lspi.py): one affine policy per
# Q1 node (log10 Q1 = 2 ... 9), every transition's cost relabelled to each node, the policies
# interpolated in log10 Q1 (the observation's last entry with q1_range).
# `ema-degradation train --algo lspi_q1`. How these were chosen: docs/learned.md. Settings that
# differ from lspi.yml:
# - preview_steps 60: with 20 samples of the reference even the causal LQT, re-designed at each
#   Q1, stays far from the optimum on the held-out episodes; with 60 it comes close.
# - action_limit 50 rad, the env's default and the bound J* is computed with: at Q1 = 1e2 the
#   optimum commands nearly all of it, and a bound above J*'s would let an agent "beat" the
#   optimum (J/J* < 1). exploration_std 0.04 keeps sigma at 2 rad (lspi.yml: 0.2 x 10 rad).
# - q1_range up to 1e9, not 1e10: a node at 1e10 can become closed-loop unstable during training,
#   and its episodes then flood the data all nodes share.
# - buffer_size 64000: the quadratic of a 67-entry observation has 2415 monomials; 64k transitions
#   per fit.
EMADegradation-v0:
  n_envs: 16
  n_timesteps: !!float 1.6e5
  policy: 'ScheduledLinearPolicy'
  normalize: false
  env_kwargs:
    q1_range: [100.0, 1000000000.0]
    preview_steps: 60
    action_limit: 50.0
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  eval_env_kwargs:
    episode_steps: 3000
  q1_nodes: [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
  gamma: 0.99
  n_steps: 1000
  exploration_std: 0.04
  buffer_size: 64000
  ridge: !!float 1e-8
