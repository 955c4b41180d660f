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
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from ema_env.config import EnvConfig

from .residual import BaseController, residual_action

__all__ = ["AgentRows", "LinearActor", "NetworkActor", "ObservationActor", "linear_actor", "network_actor", "push_frame"]


def push_frame(stack: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The stack (n, k·d) with its oldest frame dropped and ``frame`` (n, d) appended (SB3's
    ``VecFrameStack`` order: oldest first)."""
    d = frame.shape[1]
    out = np.empty_like(stack)
    out[:, :-d] = stack[:, d:]
    out[:, -d:] = frame
    return out


@dataclass(frozen=True)
class ObservationActor:
    """What the deterministic actors of the compiled loop share: the observation as the numpy actor
    feeds it, ``x = clip((float32(o) − mean) / std, ±clip_obs)`` (no normalisation when ``mean`` is
    None), and the output's ``post``: "none", "clip" (to ``[low, high]``) or "tanh"."""

    mean: np.ndarray | None
    std: np.ndarray | None
    clip_obs: float
    post: str
    low: float
    high: float

    def transform(self, obs: np.ndarray) -> np.ndarray:
        """``x`` of observations (n, D)."""
        x = np.asarray(obs, dtype=np.float32).astype(np.float64)
        return x if self.mean is None else np.clip((x - self.mean) / self.std, -self.clip_obs, self.clip_obs)

    def finish(self, y: np.ndarray) -> np.ndarray:
        """The actions (n,) of the network's outputs ``y`` (n,): ``post(y)``."""
        if self.post == "tanh":
            return np.tanh(y)
        return np.clip(y, self.low, self.high) if self.post == "clip" else y


@dataclass(frozen=True)
class LinearActor(ObservationActor):
    """A deterministic actor that is one linear map of the (normalised) observation
    (:class:`ObservationActor`), ``a = post(W x + b)``. For a policy scheduled on ``log10 Q1``
    (``nodes``), ``W``/``b`` are per node (n, d), (n,) and act on ``x`` without its last entry
    ``q``, weighted by :func:`~train.rl.gain_schedule.schedule_weights` of ``q``."""

    W: np.ndarray
    b: np.ndarray
    nodes: np.ndarray | None = None

    def gains(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row ``(W (n, D), b (n,))`` on the whole normalised observation for rows whose
        observations are ``obs`` (n, D): constant for a plain actor; for a scheduled one, fixed by
        the episode's ``q`` (the last entry, constant within an episode)."""
        n = obs.shape[0]
        if self.nodes is None:
            return np.broadcast_to(self.W, (n, self.W.shape[-1])).copy(), np.full(n, float(self.b))
        from .gain_schedule import schedule_weights

        w = schedule_weights(self.transform(obs)[:, -1], self.nodes)  # (n, nodes)
        W = np.zeros((n, obs.shape[1]))
        W[:, :-1] = w @ self.W
        return W, w @ self.b

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n,) as the compiled loop computes them (per row: its gains, then the map)."""
        x = self.transform(obs)
        W, b = self.gains(obs)
        return self.finish(np.einsum("nd,nd->n", W, x) + b)


def _one_action_plain(agent: Any) -> bool:
    """Whether the agent acts on one observation frame without a residual base, with one action:
    the actors the compiled loop can run."""
    return agent.frame_stack == 1 and agent.residual is None and int(np.prod(agent.action_space.shape)) == 1


def _checked(actor: Any, agent: Any, reference: Callable[[np.ndarray], np.ndarray], check_samples: int, tol: float,
             seed: int) -> Any:
    """``actor`` if it agrees with ``reference`` to ``tol`` on random observations
    (:func:`~train.rl.fast_actor.probe_observations`, over a ``Q1`` schedule's nodes too), else None."""
    from .fast_actor import probe_observations

    probe = probe_observations(agent, actor.mean, actor.std, getattr(actor, "nodes", None), check_samples, seed)
    want = np.asarray(reference(probe), dtype=np.float64).reshape(-1)
    got = actor(probe)
    if want.shape != got.shape or not np.allclose(got, want, rtol=tol, atol=tol):
        return None
    return actor


def linear_actor(agent: Any, reference: Callable[[np.ndarray], np.ndarray], check_samples: int = 256,
                 tol: float = 1e-12, seed: int = 1) -> LinearActor | None:
    """The agent's actor as a :class:`LinearActor` if it is one (ARS, LSPI and its ``Q1`` schedule;
    one action, no frame stack, no residual base), checked against ``reference`` (the numpy actor
    the rollout engine would otherwise call) on random observations to ``tol``; else None."""
    if not _one_action_plain(agent):
        return None
    from .fast_actor import actor_layers, normalizer_stats
    from .gain_schedule import ScheduledLinearPolicy

    policy = agent.model.policy
    nodes = None
    low, high = float(agent.action_space.low[0]), float(agent.action_space.high[0])
    if isinstance(policy, ScheduledLinearPolicy):
        nodes, Wn, bn = policy.gains()
        W, b, post, low, high = Wn[:, 0, :], bn[:, 0], "clip", -1.0, 1.0
    else:
        found = actor_layers(agent.model)
        if found is None:
            return None
        layers, post = found
        kinds = [kind for kind, _ in layers]
        if kinds == ["linear", "tanh"] and post == "none":
            post = "tanh"
        elif kinds != ["linear"]:
            return None
        Wt, bias = layers[0][1]
        W, b = Wt[:, 0].copy(), float(bias[0])
    mean, std, clip_obs = normalizer_stats(agent)
    actor = LinearActor(mean=mean, std=std, clip_obs=clip_obs, post=post, low=low, high=high, W=W,
                        b=np.asarray(b, dtype=np.float64), nodes=nodes)
    return _checked(actor, agent, reference, check_samples, tol, seed)


@dataclass(frozen=True)
class NetworkActor(ObservationActor):
    """A deterministic actor that is a feed-forward network of the (normalised) observation
    (:class:`ObservationActor`): ``hˡ⁺¹ = act_l(W_l hˡ + b_l)`` over ``layers`` (``(W (out, in),
    b (out,), activation)``, activation "none", "relu" or "tanh"), ``a = post(h^L)`` with ``post``
    "none" or "clip": SB3's SAC, TD3 and PPO actors. The layers of
    :func:`ema_env.batched.run_network_policy`."""

    layers: tuple[tuple[np.ndarray, np.ndarray, str], ...]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n,) of observations (n, D) (numpy's products: the compiled loop's to rounding)."""
        x = self.transform(obs)
        for W, b, act in self.layers:
            x = x @ W.T + b
            if act == "relu":
                x = np.maximum(x, 0.0)
            elif act == "tanh":
                x = np.tanh(x)
        return self.finish(x[:, 0])


def network_actor(agent: Any, reference: Callable[[np.ndarray], np.ndarray], check_samples: int = 256,
                  tol: float = 1e-12, seed: int = 1) -> NetworkActor | None:
    """The agent's actor as a :class:`NetworkActor` if it is one (a composition of ``Linear``,
    ``ReLU`` and ``Tanh`` with one action, no frame stack, no residual base; not a ``Q1`` schedule:
    :func:`linear_actor`), checked against ``reference`` (the numpy actor the rollout engine would
    otherwise call) on random observations to ``tol``; else None."""
    if not _one_action_plain(agent):
        return None
    from .fast_actor import actor_layers, normalizer_stats
    from .gain_schedule import ScheduledLinearPolicy

    if isinstance(agent.model.policy, ScheduledLinearPolicy):
        return None
    found = actor_layers(agent.model)
    if found is None:
        return None
    kinds, post = found
    layers: list[list[Any]] = []
    for kind, params in kinds:
        if kind == "linear":
            Wt, bias = params
            layers.append([np.ascontiguousarray(Wt.T), np.asarray(bias, dtype=np.float64), "none"])
        elif not layers or layers[-1][2] != "none":  # an activation not after a linear layer
            return None
        else:
            layers[-1][2] = kind
    if not layers or layers[-1][0].shape[0] != 1:
        return None
    mean, std, clip_obs = normalizer_stats(agent)
    actor = NetworkActor(mean=mean, std=std, clip_obs=clip_obs, post=post, low=float(agent.action_space.low[0]),
                         high=float(agent.action_space.high[0]), layers=tuple((W, b, act) for W, b, act in layers))
    return _checked(actor, agent, reference, check_samples, tol, seed)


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
        self._agent = agent
        runs = agent.trained_config if config is None else config
        self._observes_state = runs.observation == "state"
        if self._residual is not None:
            trained = agent.trained_config
            design = trained if config is None else replace(config, weights=trained.weights)
            self._base = BaseController(design, self._residual.base, self.rows, self._residual.base_preview_steps)

    @cached_property
    def linear(self) -> LinearActor | None:
        """The actor as one linear map of the observation (ARS, LSPI, LSPI scheduled on ``Q1``), else
        None. Found on first use (``predict`` never needs it)."""
        return linear_actor(self._agent, self._act)

    @cached_property
    def network(self) -> LinearActor | NetworkActor | None:
        """The actor as :func:`ema_env.batched.run_network_policy` runs it: :attr:`linear`, else a
        :class:`NetworkActor` (SAC, TD3, PPO), else None (a frame stack, a residual base)."""
        return self.linear if self.linear is not None else network_actor(self._agent, self._act)

    @property
    def compilable_network(self) -> bool:
        """The rows run in the compiled loop (:meth:`network_policy`): the actor is a network of the
        state observation. Its products sum in another order than numpy's: the actions agree to
        ~1e-15, and where that moves a float32 rounding of the observation, J to ~1e-10."""
        return self._observes_state and self.network is not None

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

    def network_policy(self, obs: np.ndarray) -> dict[str, Any]:
        """Keyword arguments of :func:`ema_env.batched.run_network_policy` for rows whose first
        observations are ``obs`` (rows, D) (a linear actor: one layer, with a ``Q1`` schedule gains
        per row that follow each row's ``Q1``).

        Raises:
            RuntimeError: the actor is not a network the loop runs (``compilable_network`` is false).
        """
        net = self.network
        if net is None:
            raise RuntimeError("network_policy: this agent's actor is not a feed-forward network of its observation")
        if isinstance(net, LinearActor):
            W, b = net.gains(obs)
            layers: Any = [(W[:, None, :], b[:, None], "none")]
            rows: Any = np.arange(obs.shape[0])
        else:
            layers, rows = net.layers, None
        return {"layers": layers, "gain_rows": rows, "mean": net.mean, "std": net.std, "clip_obs": net.clip_obs,
                "post": net.post, "low": net.low, "high": net.high, "round_obs": True}

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The rollout engine's call: normalised actions (rows,)."""
        return np.asarray(self.actions(obs64, obs), dtype=np.float64).reshape(-1)
