"""The policies the evaluation runs, and their adapters to the rollout engine.

Analytic policies by name (:data:`ANALYTIC`): each :class:`controllers.LQTPolicy` method/horizon
(``exact``, ``exact_inf``, ``paper``, ``paper_inf``, ``causal``, ``classical``,
``classical_inf``) and ``zero`` (u = 0). Trained agents are loaded from a folder
(:func:`train.rl.agents.load_agent`, with their frozen observation normalisation); an agent runs
with the observation layout and action scale it was trained with (``preview_steps``,
``action_limit``: :data:`AGENT_INTERFACE_KEYS`) and acts through a verified numpy copy of its
deterministic actor (:mod:`train.rl.fast_actor`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers import FeedbackLaw, LQTPolicy
from ema_env.config import EnvConfig

__all__ = [
    "ANALYTIC",
    "AGENT_INTERFACE_KEYS",
    "PolicyEntry",
    "make_policies",
    "AnalyticRows",
    "AgentRows",
    "design_policies",
]

#: Analytic policies by name: (LQTPolicy method, horizon); "zero" applies u = 0.
ANALYTIC: dict[str, tuple[str, str] | None] = {
    "exact": ("exact", "finite"),
    "exact_inf": ("exact", "infinite"),
    "paper": ("paper", "finite"),
    "paper_inf": ("paper", "infinite"),
    "causal": ("causal", "infinite"),
    "classical": ("classical", "finite"),
    "classical_inf": ("classical", "infinite"),
    "zero": None,
}
#: Observation/action interface kwargs an agent brings from its training configuration.
AGENT_INTERFACE_KEYS = ("preview_steps", "action_limit", "observation_dtype")


@dataclass
class PolicyEntry:
    """A policy to evaluate: ``kind`` "analytic" (``spec``: (method, horizon) or None for zero) or
    "agent" (``spec``: the loaded :class:`train.rl.agents.TrainedAgent`)."""

    name: str
    kind: str
    spec: Any


def make_policies(names: Sequence[str] = (), agent_paths: Sequence[str | Path] = ()) -> list[PolicyEntry]:
    """Policy entries for analytic names (see :data:`ANALYTIC`) and agent folders.

    Raises:
        ValueError: an unknown name, duplicate names, or an agent folder that cannot be loaded
            (:class:`train.rl.agents.AgentLoadError`, a ``ValueError``).
    """
    out = []
    for name in names:
        if name not in ANALYTIC:
            raise ValueError(f"unknown policy {name!r}; analytic policies: {sorted(ANALYTIC)}")
        out.append(PolicyEntry(name, "analytic", ANALYTIC[name]))
    if agent_paths:
        from ..rl.agents import load_agent  # heavy (torch): only when agents are evaluated

        for path in agent_paths:
            agent = load_agent(path)
            out.append(PolicyEntry(agent.name, "agent", agent))
    seen = [p.name for p in out]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    if dup:
        raise ValueError(f"policy names must be unique, got duplicates {dup}")
    return out


def design_policies(entries: Sequence[PolicyEntry], config: EnvConfig) -> tuple[list[LQTPolicy | None], dict[str, str]]:
    """The analytic policies of ``entries`` built for ``config``; those that cannot be designed
    for it (an infinite-horizon Riccati equation without an accurate stabilising solution, a
    recursion that does not converge) are returned as ``{name: reason}`` instead."""
    from controllers import DAREError

    policies: list[LQTPolicy | None] = []
    failed: dict[str, str] = {}
    for p in entries:
        if p.spec is None:
            policies.append(None)
            continue
        try:
            policies.append(LQTPolicy(config, method=p.spec[0], horizon=p.spec[1]))
        except (DAREError, RuntimeError, FloatingPointError, ZeroDivisionError) as exc:
            failed[p.name] = f"{type(exc).__name__}: {exc}"
    return policies, failed


class AnalyticRows:
    """Analytic policies, one row each, applied together through one :class:`FeedbackLaw`
    (``u_i = −K_i[k] z_i − Kw_i w_i + f_i[k]``; ``None`` is the zero policy)."""

    needs_env_observation = False

    def __init__(self, policies: Sequence[LQTPolicy | None], config: EnvConfig) -> None:
        self.policies = list(policies)
        self.config = config
        self.rows = len(self.policies)
        self.law: FeedbackLaw | None = None
        self.failed: dict[int, str] = {}

    def start(self, references: Sequence[np.ndarray]) -> None:
        designs = []
        for i, (pol, ref) in enumerate(zip(self.policies, references)):
            if pol is None:
                designs.append(None)
                continue
            try:
                designs.append(pol.design(ref))
            except (RuntimeError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
                self.failed[i] = f"{type(exc).__name__}: {exc}"
                designs.append(None)
        self.law = FeedbackLaw.from_designs(designs, N=self.config.episode_steps,
                                            window=self.config.preview_steps + 1)

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return self.law.control(k, obs64) / self.config.action_limit


class AgentRows:
    """A trained agent on ``rows`` rows, through the numpy copy of its deterministic actor."""

    needs_env_observation = True

    def __init__(self, agent: Any, rows: int = 1) -> None:
        from ..rl.fast_actor import numpy_actor

        self.rows = rows
        self._act = numpy_actor(agent)

    def start(self, references: Sequence[np.ndarray]) -> None:
        return None

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(obs), dtype=np.float64).reshape(-1)
