"""A numpy copy of a trained agent's deterministic actor, for fast evaluation.

SB3's ``model.predict`` costs ~100-200 µs per call on this CPU for a small MLP (torch's per-op
overhead), which dominates long evaluations (the paper's Fig. 3 is 300000 steps). The
deterministic policies of SB3's MLP actors are compositions of ``Linear``, ``ReLU`` and ``Tanh``
layers; :func:`numpy_actor` rebuilds that composition with numpy (~10 µs per call) and checks it
against ``agent.predict`` on random observations before it is used. Anything it does not recognise
falls back to ``agent.predict``.

- SAC: ``tanh(mu(latent_pi(x)))`` (``squash_output``: actions already in [-1, 1]).
- TD3: ``mu(x)`` (its last layer is a ``Tanh``).
- PPO: ``action_net(mlp_extractor.policy_net(x))``, clipped to the action bounds.
- ARS and LSPI: ``action_net(x)`` (sb3-contrib's ``LinearPolicy``: one ``Linear``, then ``Tanh``
  when squashed; otherwise clipped).
- LSPI conditioned on ``Q1`` (``lspi_q1``): :func:`~train.rl.gain_schedule.scheduled_action`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["numpy_actor"]


def _layers(module: Any) -> list[tuple[str, Any]] | None:
    import torch.nn as nn

    out: list[tuple[str, Any]] = []
    mods = list(module) if isinstance(module, nn.Sequential) else [module]
    for m in mods:
        if isinstance(m, nn.Sequential):
            sub = _layers(m)
            if sub is None:
                return None
            out += sub
        elif isinstance(m, nn.Linear):
            W = m.weight.detach().cpu().numpy().astype(np.float64)
            b = (m.bias.detach().cpu().numpy().astype(np.float64) if m.bias is not None
                 else np.zeros(W.shape[0]))
            out.append(("linear", (np.ascontiguousarray(W.T), b)))
        elif isinstance(m, nn.ReLU):
            out.append(("relu", None))
        elif isinstance(m, nn.Tanh):
            out.append(("tanh", None))
        elif isinstance(m, nn.Identity):
            continue
        else:
            return None
    return out


def _run(layers: list[tuple[str, Any]], x: np.ndarray) -> np.ndarray:
    for kind, p in layers:
        if kind == "linear":
            x = x @ p[0] + p[1]
        elif kind == "relu":
            np.maximum(x, 0.0, out=x)
        else:
            np.tanh(x, out=x)
    return x


def _actor_layers(model: Any) -> tuple[list[tuple[str, Any]], str] | None:
    """(layers, post) with post "none" (already in [-1, 1]) or "clip"."""
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.torch_layers import FlattenExtractor

    pol = model.policy
    if isinstance(model, SAC):
        actor = pol.actor
        if not isinstance(actor.features_extractor, FlattenExtractor):
            return None
        a, b = _layers(actor.latent_pi), _layers(actor.mu)
        return (None if a is None or b is None else (a + b + [("tanh", None)], "none"))
    if isinstance(model, TD3):
        actor = pol.actor
        if not isinstance(actor.features_extractor, FlattenExtractor):
            return None
        a = _layers(actor.mu)
        return None if a is None else (a, "none")
    from sb3_contrib.ars.policies import ARSPolicy

    if isinstance(pol, ARSPolicy):  # ARS, BatchedARS, LSPI (its LinearPolicy)
        a = _layers(pol.action_net)
        return None if a is None else (a, "none" if pol.squash_output else "clip")
    if isinstance(model, PPO):
        if not isinstance(pol.pi_features_extractor, FlattenExtractor) or pol.squash_output:
            return None
        a, b = _layers(pol.mlp_extractor.policy_net), _layers(pol.action_net)
        return None if a is None or b is None else (a + b, "clip")
    return None


def actor_layers(model: Any) -> tuple[list[tuple[str, Any]], str] | None:
    """``_actor_layers`` of ``model``, None also when reading its layers raises (not recognised)."""
    try:
        return _actor_layers(model)
    except Exception:  # noqa: BLE001 - any surprise: not recognised
        return None


def normalizer_stats(agent: Any) -> tuple[np.ndarray | None, np.ndarray | None, float]:
    """``(mean, std, clip_obs)`` of the agent's observation normalisation (of the stacked
    observation), ``(None, None, inf)`` without one."""
    norm = agent.normalizer
    if norm is None or not getattr(norm, "norm_obs", False):
        return None, None, np.inf
    mean = np.asarray(norm.obs_rms.mean, dtype=np.float64)
    std = np.sqrt(np.asarray(norm.obs_rms.var, dtype=np.float64) + norm.epsilon)
    return mean, std, float(norm.clip_obs)


def probe_observations(agent: Any, mean: np.ndarray | None, std: np.ndarray | None, nodes: np.ndarray | None,
                       samples: int, seed: int) -> np.ndarray:
    """``samples`` random float32 observations of what the network takes (stacked, augmented) to
    check a copy of the actor on: the normalisation's mean ± 3 std (else in [-1, 1]); with a ``Q1``
    schedule's ``nodes``, ``log10 Q1`` over and beyond them."""
    rng = np.random.default_rng(seed)
    d = int(np.prod(agent.model.observation_space.shape))
    if mean is not None:
        probe = mean + 3.0 * std * rng.uniform(-1, 1, size=(samples, d))
    else:
        probe = rng.uniform(-1, 1, size=(samples, d))
    if nodes is not None:
        probe[:, -1] = rng.uniform(nodes[0] - 1.0, nodes[-1] + 1.0, size=samples)
    return probe.astype(np.float32)


def numpy_actor(agent: Any, check_samples: int = 256, tol: float = 1e-5, seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """``act(raw_obs (n, frame_stack · d)) -> actions (n, m)`` equal to
    ``agent.act_stacked(raw_obs, deterministic=True)`` (for ``frame_stack = 1`` the same as
    ``agent.predict``).

    The copy is verified on ``check_samples`` random observations (within the training
    observation box's plausible range: the normalisation's mean ± 3 std); if it differs by more
    than ``tol`` anywhere, or the architecture is not recognised, ``agent.predict`` is returned
    instead.
    """
    def slow(obs: np.ndarray) -> np.ndarray:
        a = agent.act_stacked(obs, deterministic=True)
        return np.asarray(a, dtype=np.float64).reshape(obs.shape[0], -1)

    from .gain_schedule import ScheduledLinearPolicy, scheduled_action

    nodes = None
    if isinstance(agent.model.policy, ScheduledLinearPolicy):  # LSPI conditioned on Q1
        nodes, W, b = agent.model.policy.gains()

        def core(x: np.ndarray) -> np.ndarray:
            return scheduled_action(x, nodes, W, b)
    else:
        found = actor_layers(agent.model)  # None (any surprise too): use the exact path
        if found is None:
            return slow
        layers, post = found

        def core(x: np.ndarray) -> np.ndarray:
            y = _run(layers, x)
            return np.clip(y, low, high) if post == "clip" else y
    mean, std, clip = normalizer_stats(agent)  # statistics of the stacked observation
    low = np.asarray(agent.action_space.low, dtype=np.float64)
    high = np.asarray(agent.action_space.high, dtype=np.float64)

    def fast(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).astype(np.float64)  # SB3 feeds float32
        if mean is not None:
            x = np.clip((x - mean) / std, -clip, clip)
        return core(x)

    probe = probe_observations(agent, mean, std, nodes, check_samples, seed)
    if not np.allclose(fast(probe), slow(probe), rtol=0, atol=tol):
        return slow
    return fast
