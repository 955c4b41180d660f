# A residual learned by least-squares policy iteration (train/rl/lspi.py) on top of a model-based
# controller (train/rl/residual.py): the env's action is clip(a_base + residual_scale * a), the
# agent observes [obs, a_base], and LSPI's first policy is a = 0, i.e. the base controller.
# `ema-degradation train --algo residual_lspi [--hyperparams base:classical]`. The env and the
# LSPI settings are lspi.yml's except gamma 0.995: started at a base designed with gamma 0.999,
# a 0.99-horizon policy iteration moves away from it towards its own (shorter-sighted) optimum.
# residual_scale 1: the residual has the authority of a whole policy (LSPI's affine residual
# over an affine base is an affine policy of the same observation).
# base_preview_steps (not set: the env's preview_steps) designs the base for a shorter window than
# the agent's, e.g. `--env-kwargs preview_steps:60 --hyperparams base_preview_steps:20`: a residual
# that sees 60 samples of the reference over the 20-step causal LQT. How these were chosen:
# docs/learned.md.
EMADegradation-v0:
  n_envs: 16
  n_timesteps: !!float 2e5
  policy: 'LinearPolicy'
  normalize: false
  env_kwargs:
    preview_steps: 20
    action_limit: 10.0
    initial_state: random
    init_kwargs:
      d: 15.0
    episode_steps: 1000
  eval_env_kwargs:
    episode_steps: 3000
  base: causal
  residual_scale: 1.0
  gamma: 0.995
  n_steps: 1000
  exploration_std: 0.2
  buffer_size: 200000
  ridge: !!float 1e-8
