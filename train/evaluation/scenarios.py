"""The scenario suite: fixed, named episodes that every policy runs.

- ``fig2_q1=…``: the paper's Fig. 2, ``N = 30000`` (300 s), ``Q1 ∈ {1e2, 1e8, 1e9}``. The paper
  does not print Fig. 2's reference; we use a square wave of amplitude 1 rad and period 100 s
  (three periods: every transient settles before the next edge).
- ``fig3_q1=…``: the paper's Fig. 3, constant 1-rad reference, ``N = 300000`` (3000 s).
- ``heldout_…``: 20 episodes of 3000 steps with random initial states, seeds 900000…900019
  (never used for training or tuning): 10 ``random_steps``, 5 ``square`` and 5 ``sine`` with
  amplitude and period drawn per episode from a generator seeded with 4242.

All scenarios use the default cost (``Q = 4000``, ``R = 1``; Fig. 2/3 set ``Q1``) with the
terminal term (``terminal_cost=True``), so ``J = Σ U_k + Φ_N`` is the paper's (25) without ``½``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = [
    "Scenario",
    "Q1_VALUES",
    "SUITES",
    "HELDOUT_SEED",
    "paper_scenarios",
    "heldout_scenarios",
    "heldout_at_paper_q1",
    "suite",
    "select_scenarios",
    "cap_horizon",
    "q1_name",
]

#: The paper's three values of Q1 (Fig. 2, Fig. 3).
Q1_VALUES = (1e2, 1e8, 1e9)
#: First seed of the held-out episodes (never used to train or tune).
HELDOUT_SEED = 900_000
SUITES = ("default", "paper", "fig2", "fig3", "heldout", "heldout_q1", "quick")


@dataclass(frozen=True)
class Scenario:
    """One episode: ``gym.make("EMADegradation-v0", **env_kwargs).reset(seed=seed)``."""

    name: str
    group: str  # "fig2", "fig3", "heldout"
    env_kwargs: dict[str, Any]
    seed: int

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "group": self.group, "env_kwargs": self.env_kwargs, "seed": self.seed}


def q1_name(q1: float) -> str:
    """``1e+08`` → ``"1e8"``."""
    return f"{q1:.0e}".replace("+0", "").replace("+", "")


def paper_scenarios(figure: int) -> list[Scenario]:
    """Fig. 2 (``figure=2``) or Fig. 3 (``figure=3``) at the paper's three ``Q1``."""
    out = []
    for q1 in Q1_VALUES:
        if figure == 2:
            kw: dict[str, Any] = dict(reference="square", reference_kwargs={"amplitude": 1.0, "period": 100.0},
                                      episode_steps=30_000)
        elif figure == 3:
            kw = dict(reference="constant", reference_kwargs={"value": 1.0}, episode_steps=300_000)
        else:
            raise ValueError(f"figure must be 2 or 3, got {figure!r}")
        kw.update(Q1=q1, terminal_cost=True)
        out.append(Scenario(f"fig{figure}_q1={q1_name(q1)}", f"fig{figure}", kw, seed=0))
    return out


def heldout_scenarios(n_random: int = 10, n_square: int = 5, n_sine: int = 5) -> list[Scenario]:
    """The held-out episodes (module docstring): ``n_random`` random_steps, then ``n_square``
    square and ``n_sine`` sine references, seeds from :data:`HELDOUT_SEED` on."""
    rng = np.random.default_rng(4242)
    params = {
        kind: [dict(amplitude=float(rng.uniform(0.3, 1.0)), period=float(rng.uniform(4.0, 20.0))) for _ in range(n)]
        for kind, n in (("square", n_square), ("sine", n_sine))
    }
    base = dict(episode_steps=3000, initial_state="random", terminal_cost=True)
    out = []
    seed = HELDOUT_SEED
    for i in range(n_random):
        out.append(Scenario(f"heldout_random_steps_{i:02d}", "heldout", {**base, "reference": "random_steps"}, seed))
        seed += 1
    for kind in ("square", "sine"):
        for i, p in enumerate(params[kind]):
            kw = {**base, "reference": kind, "reference_kwargs": {k: round(v, 4) for k, v in p.items()}}
            out.append(Scenario(f"heldout_{kind}_{i:02d}", "heldout", kw, seed))
            seed += 1
    return out


def heldout_at_paper_q1() -> list[Scenario]:
    """The held-out episodes at each of the paper's ``Q1`` (:data:`Q1_VALUES`), one group per
    ``Q1`` (``heldout_q1=1e2`` …): the same episodes, the cost weighted by that ``Q1``."""
    return [replace(s, name=f"{s.name}_q1={q1_name(q1)}", group=f"heldout_q1={q1_name(q1)}",
                    env_kwargs={**s.env_kwargs, "Q1": q1})
            for q1 in Q1_VALUES for s in heldout_scenarios()]


def suite(name: str = "default") -> list[Scenario]:
    """The named scenario suite: ``default`` (Fig. 2 + Fig. 3 + held-out), ``paper`` (Fig. 2 +
    Fig. 3), ``heldout``, ``fig2``, ``fig3``, ``heldout_q1`` (the held-out episodes at each of
    the paper's three ``Q1``: for agents conditioned on ``Q1``), or ``quick`` (Fig. 2 and 5
    held-out episodes: 2 random_steps, 2 square, 1 sine; for smoke runs)."""
    if name == "default":
        return paper_scenarios(2) + paper_scenarios(3) + heldout_scenarios()
    if name == "paper":
        return paper_scenarios(2) + paper_scenarios(3)
    if name == "fig2":
        return paper_scenarios(2)
    if name == "fig3":
        return paper_scenarios(3)
    if name == "heldout":
        return heldout_scenarios()
    if name == "heldout_q1":
        return heldout_at_paper_q1()
    if name == "quick":
        held = heldout_scenarios()
        return paper_scenarios(2) + [held[0], held[1], held[10], held[11], held[15]]
    raise ValueError(f"suite must be one of {SUITES}, got {name!r}")


def cap_horizon(scenarios: Sequence[Scenario], horizon: int | None) -> list[Scenario]:
    """The scenarios with every episode capped at ``horizon`` steps (``None``: unchanged)."""
    if horizon is None:
        return list(scenarios)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"--horizon must be an integer >= 1, got {horizon!r}")
    return [replace(s, env_kwargs={**s.env_kwargs, "episode_steps": min(horizon, s.env_kwargs["episode_steps"])})
            for s in scenarios]


def select_scenarios(suite_name: str, only: Sequence[str] | None = None, horizon: int | None = None) -> list[Scenario]:
    """The suite's scenarios, restricted to the names or groups in ``only`` and capped at
    ``horizon`` steps (:func:`cap_horizon`). Raises ``ValueError`` naming the bad argument."""
    scen = suite(suite_name)
    if only:
        wanted = set(only)
        unknown = sorted(w for w in wanted if not any(s.name == w or s.group == w for s in scen))
        if unknown:
            names = sorted({s.group for s in scen} | {s.name for s in scen})
            raise ValueError(f"--scenarios {unknown} not in suite {suite_name!r}; accepted: {names}")
        scen = [s for s in scen if s.name in wanted or s.group in wanted]
    return cap_horizon(scen, horizon)
