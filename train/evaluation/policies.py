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
AGENT_INTERFACE_KEYS = ("preview_steps", "action_limit", "observation_dtype", "observation", "sensors")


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
    recursion that does not converge, a design whose arrays do not fit in memory, such as the causal LQT's
    ``H × H`` reference generator of a huge ``preview_steps``) are returned as ``{name: reason}`` instead."""
    from controllers import DAREError

    policies: list[LQTPolicy | None] = []
    failed: dict[str, str] = {}
    for p in entries:
        if p.spec is None:
            policies.append(None)
            continue
        try:
            policies.append(LQTPolicy(config, method=p.spec[0], horizon=p.spec[1],
                                      estimator="kalman" if config.observation == "output" else None))
        except (DAREError, RuntimeError, FloatingPointError, ZeroDivisionError, MemoryError) as exc:
            failed[p.name] = f"{type(exc).__name__}: {exc}"
    return policies, failed


class _Estimates:
    """The batched Kalman filter of rows that see ``y`` (``observation="output"``), shared by the
    rows (same sensors, noise and prior), and the estimates it made (for the estimation RMSE)."""

    def __init__(self, config: EnvConfig, rows: int) -> None:
        from controllers.estimation import initial_state_prior, kalman_filter_for

        self.config = config
        self.rows = rows
        self.p = len(config.sensors)
        self.filter = kalman_filter_for(config)
        self.mean, _ = initial_state_prior(config)
        self.history: list[np.ndarray] = []

    def start(self) -> None:
        self.filter.reset(self.mean, n_rows=self.rows)
        self.history = []

    def state_observation(self, obs64: np.ndarray) -> np.ndarray:
        """``[ẑ_{k|k}, r_k … r_{k+H}]`` from ``[y_k, r_k … r_{k+H}]``."""
        zhat = np.asarray(self.filter.update(obs64[:, : self.p])).reshape(self.rows, 6)
        self.history.append(zhat.copy())
        return np.concatenate([zhat, obs64[:, self.p :]], axis=1)

    def applied(self, a: np.ndarray) -> None:
        """The time update with the inputs the env applies (``clip(a) · action_limit``)."""
        self.filter.predict(np.clip(a, -1.0, 1.0) * self.config.action_limit)

    def estimates(self) -> np.ndarray:
        """``ẑ_{k|k}`` of every step so far, (T, rows, 6)."""
        return np.stack(self.history) if self.history else np.zeros((0, self.rows, 6))


class AnalyticRows:
    """Analytic policies, one row each, applied together through one :class:`FeedbackLaw`
    (``u_i = −K_i[k] z_i − Kw_i w_i + f_i[k]``; ``None`` is the zero policy). On an env that shows
    ``y`` the law acts on the rows' Kalman estimates (the LQG), one batched filter for all rows."""

    needs_env_observation = False

    def __init__(self, policies: Sequence[LQTPolicy | None], config: EnvConfig, full_information: bool = False,
                 ) -> None:
        self.policies = list(policies)
        self.config = config
        self.rows = len(self.policies)
        self.law: FeedbackLaw | None = None
        self.failed: dict[int, str] = {}
        #: a full-information reference sees the state even where the env shows y
        self.full_information = full_information
        self.estimator = (_Estimates(config, self.rows) if config.observation == "output" and not full_information
                          else None)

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
        if self.estimator is not None:
            self.estimator.start()

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        if self.estimator is None:
            return self.law.control(k, obs64) / self.config.action_limit
        a = self.law.control(k, self.estimator.state_observation(obs64)) / self.config.action_limit
        self.estimator.applied(a)
        return a


class AgentRows:
    """A trained agent on ``rows`` rows, through the numpy copy of its deterministic actor."""

    needs_env_observation = True
    full_information = False

    def __init__(self, agent: Any, rows: int = 1, config: EnvConfig | None = None) -> None:
        from ..rl.fast_actor import numpy_actor

        self.rows = rows
        self._act = numpy_actor(agent)
        self._frames = getattr(agent, "frame_stack", 1)
        self._stack: np.ndarray | None = None
        self._residual = getattr(agent, "residual", None)
        self._base = None
        if self._residual is not None:  # the base controller: part of the policy the agent was trained
            from dataclasses import replace  # as, so designed for its training weights (Q1), as its predict()

            from ..rl.residual import BaseController

            if config is None:
                raise ValueError("a residual agent needs the configuration it runs on")
            self._base = BaseController(replace(config, weights=agent.trained_config.weights), self._residual.base, rows,
                                        self._residual.base_preview_steps)

    def start(self, references: Sequence[np.ndarray]) -> None:
        self._stack = None

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        if self._frames == 1 and self._base is None:
            return np.asarray(self._act(obs), dtype=np.float64).reshape(-1)
        from ..rl.agents import push_frame

        frame = np.asarray(obs, dtype=np.float64)
        if self._base is not None:
            a_base = self._base.act(obs64)
            frame = np.concatenate([frame, a_base[:, None]], axis=1)
        if self._stack is None:  # VecFrameStack: zeros before the episode's first frame
            self._stack = np.zeros((self.rows, self._frames * frame.shape[1]))
        self._stack = push_frame(self._stack, frame)
        a = np.asarray(self._act(self._stack), dtype=np.float64).reshape(-1)
        if self._base is not None:
            a = np.clip(a_base + self._residual[1] * a, -1.0, 1.0)
        return a


class MPCRows:
    """A receding-horizon controller (:class:`controllers.MPCController`) on ``rows`` rows: one QP
    per row and step. Unless ``thermal_model`` is given it plans with the thermal model being
    simulated (its own default is ``"abs"``). On an env that shows ``y`` it acts on the Kalman
    estimate (as :class:`AnalyticRows`)."""

    needs_env_observation = False
    full_information = False

    def __init__(self, config: EnvConfig, rows: int = 1, **kwargs: Any) -> None:
        from controllers import MPCController

        self.rows = rows
        self.config = config
        kwargs.setdefault("thermal_model", config.model.thermal_model)
        self.controller = MPCController(config, **kwargs)
        self.estimator = _Estimates(config, rows) if config.observation == "output" else None

    def start(self, references: Sequence[np.ndarray]) -> None:
        if self.config.task == "regulate":
            self.controller.reset(np.zeros((self.rows, self.config.episode_steps + 1)))
        else:
            self.controller.reset(np.stack([np.asarray(r) for r in references]))
        if self.estimator is not None:
            self.estimator.start()

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        state = obs64 if self.estimator is None else self.estimator.state_observation(obs64)
        u = self.controller.control(k, state[:, :6])
        a = np.asarray(u, dtype=np.float64).reshape(-1) / self.config.action_limit
        if self.estimator is not None:
            self.estimator.applied(a)
        return a
