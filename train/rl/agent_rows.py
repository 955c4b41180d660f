"""How a trained agent acts on a batch of rows: the one acting path of :class:`~train.rl.agents.TrainedAgent`.

:class:`AgentRows` is the row controller of the rollout engine (:class:`train.evaluation.rollout.RowController`:
``rows``, ``start``, ``act``) for an agent, and :meth:`TrainedAgent.predict` (the gym/SB3 API) acts
through the same object. Per step it

1. takes the env's observation of each row (one frame);
2. for a residual agent (:mod:`train.rl.residual`) appends the base controller's action ``a_base``
   (from the full-precision observation);
3. with ``frame_stack > 1`` pushes the frame onto the stack of the last frames (SB3's
   ``VecFrameStack``: oldest first, zeros before an episode's first frame);
4. gives the (stacked) frame to the actor: the numpy copy of the deterministic actor
   (:func:`train.rl.fast_actor.numpy_actor`) in the evaluation, the SB3 model in ``predict``;
5. for a residual agent returns :func:`train.rl.residual.residual_action` of ``a_base`` and it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ema_env.config import EnvConfig

from .residual import BaseController, residual_action

__all__ = ["AgentRows", "push_frame"]


def push_frame(stack: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The stack (n, k·d) with its oldest frame dropped and ``frame`` (n, d) appended (SB3's
    ``VecFrameStack`` order: oldest first)."""
    d = frame.shape[1]
    out = np.empty_like(stack)
    out[:, :-d] = stack[:, d:]
    out[:, -d:] = frame
    return out


class AgentRows:
    """A trained agent on ``rows`` rows of ``config`` (module docstring).

    Args:
        agent: the :class:`~train.rl.agents.TrainedAgent`.
        rows: the number of rows.
        config: the configuration the rows run (default: the agent's training configuration); a
            residual agent's base is designed for it with the weights the agent was trained with
            (the base is part of the policy it learned).
        actor: ``(n, frame_stack · d) -> (n, m)`` actions of the (stacked) raw frames; default
            the verified numpy copy of the deterministic actor.
    """

    needs_env_observation = True
    full_information = False

    def __init__(self, agent: Any, rows: int = 1, config: EnvConfig | None = None,
                 actor: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        if actor is None:
            from .fast_actor import numpy_actor

            actor = numpy_actor(agent)
        self.rows = int(rows)
        self._act = actor
        self._frames = int(agent.frame_stack)
        self._residual = agent.residual
        self._stack: np.ndarray | None = None
        self._base: BaseController | None = None
        if self._residual is not None:
            trained = agent.trained_config
            design = trained if config is None else replace(config, weights=trained.weights)
            self._base = BaseController(design, self._residual.base, self.rows, self._residual.base_preview_steps)

    def start(self, references: Sequence[np.ndarray] = (), rows: np.ndarray | None = None) -> None:
        """Episodes start in ``rows`` (default: all): their frame stacks start from zeros."""
        if rows is None:
            self._stack = None
        elif self._stack is not None:
            self._stack[rows] = 0.0

    def actions(self, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The actions (rows, m) for the rows' observations, in float64 (``obs64``) and as the env
        returns them (``obs``)."""
        if self._frames == 1 and self._base is None:
            return self._act(obs)
        frame = np.asarray(obs, dtype=np.float64)
        if self._base is not None:
            a_base = self._base.act(obs64)
            frame = np.concatenate([frame, a_base[:, None]], axis=1)
        if self._stack is None:  # VecFrameStack: zeros before the episode's first frame
            self._stack = np.zeros((self.rows, self._frames * frame.shape[1]))
        self._stack = push_frame(self._stack, frame)
        a = self._act(self._stack)
        if self._base is not None:
            a = residual_action(a_base[:, None], self._residual.scale, np.asarray(a, dtype=np.float64))
        return a

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The rollout engine's call: normalised actions (rows,)."""
        return np.asarray(self.actions(obs64, obs), dtype=np.float64).reshape(-1)
