"""A gain-scheduled affine policy: ``a = W(q) x + b(q)`` with ``q = log10 Q1`` read from the observation.

For an env with ``q1_range`` the raw observation's last entry is the episode's ``log10 Q1``
(:class:`ema_env.config.EnvConfig`); the rest ``x`` is the observation of the fixed-``Q1`` task.
The optimum of that task at one ``Q1`` is (nearly) an affine map of ``x`` whose gains change
smoothly with ``Q1`` (the causal LQT of :mod:`controllers.causal` is one per ``Q1``), so the
conditioned policy interpolates affine policies designed at ``Q1`` nodes ``q_1 < … < q_n``
(gain scheduling, e.g. Rugh & Shamma, Automatica 2000)::

    a = clip(Σ_i w_i(q) (W_i x + b_i), −1, 1),

``w_i`` the piecewise-linear ("hat") weights in ``q`` (``Σ w_i = 1``; held at the end nodes
outside ``[q_1, q_n]``). :class:`ScheduledLinearPolicy` is the SB3 policy (trained by
:class:`~train.rl.scheduled_lspi.ScheduledLSPI`); :func:`schedule_weights` and
:func:`scheduled_action` are the same map in numpy, for the fast evaluation path
(:mod:`train.rl.fast_actor`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from ema_env.validate import finite_real

__all__ = ["ScheduledLinearPolicy", "check_nodes", "schedule_weights", "scheduled_action"]


def check_nodes(q1_nodes: Any) -> np.ndarray:
    """``q1_nodes`` (``log10 Q1`` values) as a strictly increasing float array of length >= 1.

    Raises:
        ValueError: not a non-empty sequence of finite numbers in increasing order.
    """
    if isinstance(q1_nodes, (str, bytes)) or not hasattr(q1_nodes, "__len__") or len(q1_nodes) == 0:
        raise ValueError(f"q1_nodes must be a non-empty list of log10 Q1 values, got {q1_nodes!r}")
    nodes = np.array([finite_real(f"q1_nodes[{i}]", v) for i, v in enumerate(q1_nodes)], dtype=np.float64)
    if np.any(np.diff(nodes) <= 0):
        raise ValueError(f"q1_nodes must be strictly increasing, got {list(q1_nodes)!r}")
    return nodes


def schedule_weights(q: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Hat-function weights ``w (N, n)`` of ``q (N,)`` on ``nodes (n,)``: rows sum to 1, at most
    two neighbouring entries non-zero, ``w = e_1`` below ``q_1`` and ``e_n`` above ``q_n``."""
    q = np.clip(np.asarray(q, dtype=np.float64), nodes[0], nodes[-1])
    w = np.zeros((len(q), len(nodes)))
    if len(nodes) == 1:
        w[:, 0] = 1.0
        return w
    j = np.clip(np.searchsorted(nodes, q, side="right") - 1, 0, len(nodes) - 2)
    t = (q - nodes[j]) / (nodes[j + 1] - nodes[j])
    rows = np.arange(len(q))
    w[rows, j] = 1.0 - t
    w[rows, j + 1] = t
    return w


def scheduled_action(obs: np.ndarray, nodes: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``clip(Σ_i w_i(q) (W_i x + b_i), −1, 1)`` for ``obs = [x, q]`` (N, d + 1); ``W`` (n, m, d),
    ``b`` (n, m) → actions (N, m)."""
    obs = np.asarray(obs, dtype=np.float64)
    x, q = obs[:, :-1], obs[:, -1]
    w = schedule_weights(q, nodes)
    per_node = np.einsum("nd,imd->nim", x, W) + b[None]  # (N, n, m)
    return np.clip(np.einsum("ni,nim->nm", w, per_node), -1.0, 1.0)


class ScheduledLinearPolicy(BasePolicy):
    """SB3 policy ``a = clip(Σ_i w_i(q) (W_i x + b_i), −1, 1)`` (module docstring).

    Args:
        observation_space: a ``Box`` of shape ``(d + 1,)``, the last entry ``log10 Q1``.
        action_space: a ``Box`` of shape ``(m,)`` (the env's normalised action, ``[-1, 1]``).
        q1_nodes: the nodes ``q_i`` (``log10 Q1``), strictly increasing.

    Parameters ``weight`` (n, m, d) and ``bias`` (n, m) start at zero (the zero action).

    Raises:
        ValueError: bad ``q1_nodes`` or spaces.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 q1_nodes: Sequence[float] = (8.0,)) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1 \
                or observation_space.shape[0] < 2:
            raise ValueError(f"ScheduledLinearPolicy needs a flat Box observation [x, log10 Q1], got {observation_space}")
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(f"ScheduledLinearPolicy needs a flat Box action space, got {action_space}")
        nodes = check_nodes(q1_nodes)
        self.q1_nodes = [float(v) for v in nodes]
        d, m = observation_space.shape[0] - 1, action_space.shape[0]
        self.weight = nn.Parameter(th.zeros(len(nodes), m, d, dtype=th.float64), requires_grad=False)
        self.bias = nn.Parameter(th.zeros(len(nodes), m, dtype=th.float64), requires_grad=False)
        self.register_buffer("nodes", th.as_tensor(nodes, dtype=th.float64))  # saved with the gains

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(observation_space=self.observation_space, action_space=self.action_space,
                    q1_nodes=self.q1_nodes)

    # the gains as numbers (float64)
    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(nodes (n,), W (n, m, d), b (n, m))`` as float64 numpy arrays (copies)."""
        return (self.nodes.cpu().numpy().copy(), self.weight.detach().cpu().numpy().copy(),
                self.bias.detach().cpu().numpy().copy())

    def set_gains(self, W: np.ndarray, b: np.ndarray) -> None:
        """Replace every node's ``(W_i, b_i)``; shapes as :meth:`gains` returns them."""
        with th.no_grad():
            self.weight.copy_(th.as_tensor(np.asarray(W, dtype=np.float64).reshape(self.weight.shape)))
            self.bias.copy_(th.as_tensor(np.asarray(b, dtype=np.float64).reshape(self.bias.shape)))

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """:func:`scheduled_action` of the observations (no gradient: the gains are fitted, not trained)."""
        x = obs.detach().cpu().numpy().reshape(obs.shape[0], -1)
        return th.as_tensor(scheduled_action(x, *self.gains()), device=obs.device)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self(observation, deterministic).to(th.float32)
