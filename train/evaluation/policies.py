"""The policies the evaluation runs, and their adapters to the rollout engine.

Analytic policies by name (:data:`ANALYTIC`): each :class:`controllers.LQTPolicy` method/horizon
(``exact``, ``exact_inf``, ``paper``, ``paper_inf``, ``causal``, ``classical``,
``classical_inf``), ``zero`` (u = 0), and the receding-horizon controllers of :data:`MPC`
(``mpc``: :class:`controllers.MPCController` with its defaults, H = 50, planning with the
thermal model being simulated). Trained agents are loaded from a folder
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
    "MPC",
    "POLICY_NAMES",
    "MPCRows",
    "AGENT_INTERFACE_KEYS",
    "PolicyEntry",
    "make_policies",
    "AnalyticRows",
    "AgentRows",
    "design_policies",
    "limit_mpc",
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
#: Receding-horizon controllers by name: keyword arguments of :class:`controllers.MPCController`.
MPC: dict[str, dict[str, Any]] = {"mpc": {}}
#: Every policy that can be named (``--policy``).
POLICY_NAMES = (*ANALYTIC, *MPC)
#: Observation/action interface kwargs an agent brings from its training configuration.
AGENT_INTERFACE_KEYS = ("preview_steps", "action_limit", "observation_dtype")


@dataclass
class PolicyEntry:
    """A policy to evaluate: ``kind`` "analytic" (``spec``: (method, horizon) or None for zero),
    "mpc" (``spec``: MPCController keyword arguments) or "agent" (``spec``: the loaded
    :class:`train.rl.agents.TrainedAgent`)."""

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
        if name in ANALYTIC:
            out.append(PolicyEntry(name, "analytic", ANALYTIC[name]))
        elif name in MPC:
            out.append(PolicyEntry(name, "mpc", dict(MPC[name])))
        else:
            raise ValueError(f"unknown policy {name!r}; accepted: {list(POLICY_NAMES)}")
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


def limit_mpc(policies: Sequence[PolicyEntry], max_steps: int) -> None:
    """Run the MPC entries only on episodes of at most ``max_steps`` steps (one QP per step makes
    the paper's 300000-step Fig. 3 episodes take minutes each); longer ones are reported as not
    run."""
    for p in policies:
        if p.kind == "mpc":
            p.spec["max_steps"] = int(max_steps)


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


class MPCRows:
    """A receding-horizon controller (:class:`controllers.MPCController`) on ``rows`` rows: one QP
    per row and step. Unless ``thermal_model`` is given it plans with the thermal model being
    simulated (its own default is ``"abs"``)."""

    needs_env_observation = False

    def __init__(self, config: EnvConfig, rows: int = 1, **kwargs: Any) -> None:
        from controllers import MPCController

        self.rows = rows
        self.config = config
        kwargs.setdefault("thermal_model", config.model.thermal_model)
        self.controller = MPCController(config, **kwargs)

    def start(self, references: Sequence[np.ndarray]) -> None:
        if self.config.task == "regulate":
            self.controller.reset(np.zeros((self.rows, self.config.episode_steps + 1)))
        else:
            self.controller.reset(np.stack([np.asarray(r) for r in references]))

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        u = self.controller.control(k, obs64[:, :6])
        return np.asarray(u, dtype=np.float64).reshape(-1) / self.config.action_limit
