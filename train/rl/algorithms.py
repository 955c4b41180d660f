"""The reinforcement-learning algorithms ``ema-degradation train`` offers, by name (the one map
from a name to a Stable-Baselines3 class).

- ``ppo``, ``sac``, ``td3``: Stable-Baselines3.
- ``ars``: Augmented Random Search (Mania, Guy & Recht 2018; ``sb3_contrib.ARS``), with its
  ``LinearPolicy`` a static linear policy: near-optimal on linear-quadratic problems. The class is
  :class:`~train.rl.batched_ars.BatchedARS`: with ``n_envs = 2 · n_delta`` the candidates of an
  iteration run as the rows of one vectorised env; with ``n_envs = 1`` sb3-contrib's ARS as it is.
- ``lspi``: least-squares policy iteration with a quadratic Q-function and an affine policy
  (Bradtke, Ydstie & Barto 1994; Lagoudakis & Parr 2003; Kiumarsi et al. 2014 for tracking):
  model-free LQR/LQT from transitions (:mod:`train.rl.lspi`).
- ``residual_lspi``: LSPI learning a residual on top of a model-based controller (Silver et al.
  2018; Johannink et al. 2019): the env's action is ``clip(a_base + scale · a_residual)``, with the
  base controller's action in the observation (:mod:`train.rl.residual`); zero at the start: the
  base controller.
- ``lspi_q1``: the same, conditioned on the trade-off (env option ``q1_range``): one affine
  policy per ``Q1`` node from every transition with its cost relabelled to that node,
  interpolated in ``log10 Q1`` (:mod:`train.rl.scheduled_lspi`).
"""

from __future__ import annotations

__all__ = ["ALGOS", "OFF_POLICY", "RESIDUAL", "algorithm_class"]

ALGOS = ("ppo", "sac", "td3", "ars", "lspi", "lspi_q1", "residual_lspi")
#: Algorithms with a replay buffer (checkpointed with the model).
OFF_POLICY = ("sac", "td3")
#: Algorithms whose action is a residual on top of a base controller (:mod:`train.rl.residual`).
RESIDUAL = ("residual_lspi",)


def algorithm_class(algo: str) -> type:
    """The Stable-Baselines3 class of ``algo`` (``ValueError`` listing :data:`ALGOS` otherwise)."""
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"ppo": PPO, "sac": SAC, "td3": TD3}
    if algo == "ars":
        from .batched_ars import BatchedARS

        return BatchedARS
    if algo in ("lspi", "residual_lspi"):
        from .lspi import LSPI

        return LSPI
    if algo == "lspi_q1":
        from .scheduled_lspi import ScheduledLSPI

        return ScheduledLSPI
    if algo not in classes:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return classes[algo]
