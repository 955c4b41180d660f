"""The policies the evaluation runs, and their adapters to the rollout engine.

Analytic policies by name (:data:`ANALYTIC`): each :class:`controllers.LQTPolicy` method/horizon
(``exact``, ``exact_inf``, ``paper``, ``paper_inf``, ``causal``, ``classical``,
``classical_inf``), ``zero`` (u = 0), and the receding-horizon controllers of :data:`MPC`
(``mpc``: :class:`controllers.MPCController` with its defaults, H = 50, planning with the
thermal model being simulated). Trained agents are loaded by the caller (the commands load them
from their folders) and given as :class:`Agent` entries: an agent runs with
the observation layout and action scale it was trained with (``preview_steps``, ``action_limit``:
:data:`AGENT_INTERFACE_KEYS`) and acts on the rows the evaluation gives it through the row
controller it makes itself (:meth:`Agent.rows`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controllers import FeedbackLaw, LQTPolicy
from controllers.observation import KalmanLoop
from ema_env.config import EnvConfig

__all__ = [
    "ANALYTIC",
    "MPC",
    "POLICY_NAMES",
    "MPCRows",
    "AGENT_INTERFACE_KEYS",
    "Agent",
    "PolicyEntry",
    "make_policies",
    "AnalyticRows",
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


class Agent(Protocol):
    """What the evaluation needs of a trained agent (a loaded ``TrainedAgent`` is one)."""

    name: str
    #: The env kwargs it was trained with (its interface, :data:`AGENT_INTERFACE_KEYS`, and
    #: ``q1_range`` when it is conditioned on the trade-off).
    env_kwargs: dict[str, Any]

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless the :class:`EnvConfig` ``env`` has the spaces it was trained on."""

    def rows(self, config: EnvConfig, n: int) -> Any:
        """A row controller (:class:`train.evaluation.rollout.RowController`) of it on ``n`` rows of ``config``."""


@dataclass
class PolicyEntry:
    """A policy to evaluate: ``kind`` "analytic" (``spec``: (method, horizon) or None for zero),
    "mpc" (``spec``: MPCController keyword arguments) or "agent" (``spec``: an :class:`Agent`).
    ``max_steps``: run it only on episodes of at most that many steps (longer ones are reported
    as not run; None: every episode)."""

    name: str
    kind: str
    spec: Any
    max_steps: int | None = None


def make_policies(names: Sequence[str] = (), agents: Sequence[Agent] = ()) -> list[PolicyEntry]:
    """Policy entries for analytic names (see :data:`ANALYTIC`) and loaded agents (:class:`Agent`).

    Raises:
        ValueError: an unknown name or duplicate names.
        TypeError: an agent that is not an :class:`Agent` (e.g. a folder: load it first).
    """
    out = []
    for name in names:
        if name in ANALYTIC:
            out.append(PolicyEntry(name, "analytic", ANALYTIC[name]))
        elif name in MPC:
            out.append(PolicyEntry(name, "mpc", dict(MPC[name])))
        else:
            raise ValueError(f"unknown policy {name!r}; accepted: {list(POLICY_NAMES)}")
    for agent in agents:
        if not callable(getattr(agent, "rows", None)):
            raise TypeError(f"agents must be loaded agents (load_agent of the agent folder), got {agent!r}")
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
            p.max_steps = int(max_steps)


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


class AnalyticRows:
    """Analytic policies, one row each, applied together through one :class:`FeedbackLaw`
    (``u_i = −K_i[k] z_i − Kw_i w_i + f_i[k]``; ``None`` is the zero policy). On an env that shows
    ``y`` the law acts on the rows' Kalman estimates (the LQG, :class:`controllers.observation.KalmanLoop`),
    one batched filter for all rows."""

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
        self.estimator = (KalmanLoop.for_config(config, record=True)
                          if config.observation == "output" and not full_information else None)
        #: the rows act by one affine law on the state (no estimator): the rollout engine runs them
        #: in its compiled loop (:meth:`affine_law`)
        self.compilable = self.estimator is None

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
            self.estimator.start(self.rows)

    def affine_law(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K, f, Kw)`` of the rows' :class:`FeedbackLaw` (after :meth:`start`), for the compiled loop.

        Raises:
            RuntimeError: before :meth:`start`, or with an estimator (the law acts on estimates).
        """
        if self.law is None or self.estimator is not None:
            raise RuntimeError("affine_law: the rows act on the state by a law only after start(), without "
                               "an estimator")
        return self.law.K, self.law.f, self.law.Kw

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        def feedback(state: np.ndarray) -> np.ndarray:
            return self.law.control(k, state) / self.config.action_limit

        return feedback(obs64) if self.estimator is None else self.estimator.act(obs64, feedback)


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
        self.estimator = KalmanLoop.for_config(config, record=True) if config.observation == "output" else None

    def start(self, references: Sequence[np.ndarray]) -> None:
        if self.config.task == "regulate":
            self.controller.reset(np.zeros((self.rows, self.config.episode_steps + 1)))
        else:
            self.controller.reset(np.stack([np.asarray(r) for r in references]))
        if self.estimator is not None:
            self.estimator.start(self.rows)

    def act(self, k: int, obs64: np.ndarray, obs: np.ndarray) -> np.ndarray:
        def feedback(state: np.ndarray) -> np.ndarray:
            u = self.controller.control(k, state[:, :6])
            return np.asarray(u, dtype=np.float64).reshape(-1) / self.config.action_limit

        return feedback(obs64) if self.estimator is None else self.estimator.act(obs64, feedback)
