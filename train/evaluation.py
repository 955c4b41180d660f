"""The evaluation protocol: a fixed, named scenario suite, the same episodes for every policy, and
the metrics that answer "how do these policies trade tracking against winding wear?".

Scenarios (:func:`suite`):

- ``fig2_q1=…``: the paper's Fig. 2, ``N = 30000`` (300 s), ``Q1 ∈ {1e2, 1e8, 1e9}``. The paper
  does not print Fig. 2's reference; we use a square wave of amplitude 1 rad and period 100 s
  (three periods: every transient settles before the next edge).
- ``fig3_q1=…``: the paper's Fig. 3, constant 1-rad reference, ``N = 300000`` (3000 s).
- ``heldout_…``: 20 episodes of 3000 steps with random initial states, seeds 900000…900019
  (never used for training or tuning): 10 ``random_steps``, 5 ``square`` and 5 ``sine`` with
  amplitude and period drawn per episode from a generator seeded with 4242.

All scenarios use the default cost (``Q = 4000``, ``R = 1``; Fig. 2/3 set ``Q1``) with the
terminal term (``terminal_cost=True``), so ``J = Σ U_k + Φ_N`` is the paper's (25) without ``½``
and the exact LQT is its minimum on the linear model (``J / J_exact ≥ 1``).

Policies: each :class:`controllers.LQTPolicy` method/horizon (``exact``, ``exact_inf``,
``paper``, ``paper_inf``, ``causal``, ``classical``, ``classical_inf``), ``zero`` (u = 0), and
trained agents loaded from a path (:func:`train.agents.load_agent`, with their frozen observation
normalisation; an agent runs with the observation layout and action scale it was trained with:
``preview_steps``, ``action_limit``). Every policy runs on exactly the same episodes
(same reference, same initial state), deterministically, in the batched simulator.

Metrics per policy and scenario (:func:`episode_metrics`): ``J`` and its terms ``J_tracking``,
``J_input``, ``J_degradation`` (terminal parts included), ``J_ratio = J / J_exact``,
``rmse`` (tracking RMSE of θ_l over k = 0…N, rad), ``peak_temperature`` and
``final_temperature`` (K above ambient), ``sum_dd2`` (``Σ Δd_k²``, K²), ``input_energy``
(``Σ u_k² dt``, rad²·s), ``saturated_fraction`` (steps at ``|u| = action_limit``),
``ended_early`` (1 if the episode terminated before N).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ema_env.config import EnvConfig, make_config
from ema_env.cost import stage_utility, terminal_cost
from ema_env.envs._batched import BatchedEMA

from .io import atomic_write_text

__all__ = [
    "ANALYTIC",
    "Scenario",
    "Trajectory",
    "suite",
    "SUITES",
    "evaluate",
    "episode_metrics",
    "summarise",
    "register",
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
#: Weight kwargs: they change the cost, not the dynamics (a trajectory of a weight-blind policy
#: can be re-costed under other weights instead of re-simulated).
WEIGHT_KEYS = ("Q", "R", "Q1", "S_N", "P_N", "terminal_cost")
#: Observation/action interface kwargs an agent brings from its training configuration.
AGENT_INTERFACE_KEYS = ("preview_steps", "action_limit", "observation_dtype")

Q1_VALUES = (1e2, 1e8, 1e9)


@dataclass(frozen=True)
class Scenario:
    """One episode: ``gym.make("EMADegradation-v0", **env_kwargs).reset(seed=seed)``."""

    name: str
    group: str  # "fig2", "fig3", "heldout"
    env_kwargs: dict[str, Any]
    seed: int

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "group": self.group, "env_kwargs": self.env_kwargs, "seed": self.seed}


def _q1_name(q1: float) -> str:
    return f"{q1:.0e}".replace("+0", "").replace("+", "")


def _paper_scenarios(figure: int, horizon: int | None = None) -> list[Scenario]:
    out = []
    for q1 in Q1_VALUES:
        if figure == 2:
            kw = dict(reference="square", reference_kwargs={"amplitude": 1.0, "period": 100.0},
                      episode_steps=horizon or 30_000)
        else:
            kw = dict(reference="constant", reference_kwargs={"value": 1.0}, episode_steps=horizon or 300_000)
        kw.update(Q1=q1, terminal_cost=True)
        out.append(Scenario(f"fig{figure}_q1={_q1_name(q1)}", f"fig{figure}", kw, seed=0))
    return out


def _heldout_scenarios(n_random: int = 10, n_square: int = 5, n_sine: int = 5) -> list[Scenario]:
    rng = np.random.default_rng(4242)
    params = {
        "square": [dict(amplitude=float(rng.uniform(0.3, 1.0)), period=float(rng.uniform(4.0, 20.0)))
                   for _ in range(5)],
        "sine": [dict(amplitude=float(rng.uniform(0.3, 1.0)), period=float(rng.uniform(4.0, 20.0)))
                 for _ in range(5)],
    }
    base = dict(episode_steps=3000, initial_state="random", terminal_cost=True)
    out = []
    seed = 900_000
    for i in range(n_random):
        out.append(Scenario(f"heldout_random_steps_{i:02d}", "heldout", {**base, "reference": "random_steps"}, seed))
        seed += 1
    for kind, n in (("square", n_square), ("sine", n_sine)):
        for i in range(n):
            kw = {**base, "reference": kind, "reference_kwargs": {k: round(v, 4) for k, v in params[kind][i].items()}}
            out.append(Scenario(f"heldout_{kind}_{i:02d}", "heldout", kw, seed))
            seed += 1
    return out


def suite(name: str = "default") -> list[Scenario]:
    """The named scenario suite: ``default`` (Fig. 2 + Fig. 3 + held-out), ``paper`` (Fig. 2 +
    Fig. 3), ``heldout``, ``fig2``, ``fig3``, or ``quick`` (Fig. 2 and 5 held-out episodes:
    2 random_steps, 2 square, 1 sine; for smoke runs)."""
    if name == "default":
        return _paper_scenarios(2) + _paper_scenarios(3) + _heldout_scenarios()
    if name == "paper":
        return _paper_scenarios(2) + _paper_scenarios(3)
    if name == "fig2":
        return _paper_scenarios(2)
    if name == "fig3":
        return _paper_scenarios(3)
    if name == "heldout":
        return _heldout_scenarios()
    if name == "quick":
        held = _heldout_scenarios()
        return _paper_scenarios(2) + [held[0], held[1], held[10], held[11], held[15]]
    raise ValueError(f"suite must be one of {SUITES}, got {name!r}")


SUITES = ("default", "paper", "fig2", "fig3", "heldout", "quick")


def select_scenarios(suite_name: str, only: Sequence[str] | None = None, horizon: int | None = None) -> list[Scenario]:
    """The suite's scenarios, restricted to the names or groups in ``only`` and with every episode
    capped at ``horizon`` steps (smoke runs). Raises ``ValueError`` naming the bad argument."""
    scen = suite(suite_name)
    if only:
        wanted = set(only)
        scen = [s for s in scen if s.name in wanted or s.group in wanted]
        if not scen:
            raise ValueError(f"--scenarios {sorted(wanted)} matches nothing in suite {suite_name!r}")
    if horizon is not None:
        if horizon < 1:
            raise ValueError(f"--horizon must be >= 1, got {horizon}")
        scen = [Scenario(s.name, s.group, {**s.env_kwargs, "episode_steps": min(horizon, s.env_kwargs["episode_steps"])},
                         s.seed) for s in scen]
    return scen


# ----------------------------------------------------------------------------------- rollouts
@dataclass
class Trajectory:
    """One episode as simulated: states ``Z`` (T+1, 6), inputs ``U`` (T,) in rad, references
    ``r`` (N+1,), ``T`` ≤ N steps (T < N if it terminated early)."""

    Z: np.ndarray
    U: np.ndarray
    r: np.ndarray
    terminated: bool
    reason: str = ""
    meta: dict = field(default_factory=dict)


class _AnalyticRows:
    """Several analytic designs applied at once: ``u_i = −K_i[k] z_i − Kw_i w_i + f_i[k]``."""

    def __init__(self, policies: list[Any], config: EnvConfig) -> None:
        self.policies = policies
        self.config = config

    def start(self, refs: list[np.ndarray]) -> None:
        N = self.config.episode_steps
        n = len(self.policies)
        self.K = np.zeros((n, N, 6))
        self.f = np.zeros((n, N))
        W = self.config.preview_steps + 1
        self.Kw = np.zeros((n, W))
        for i, (pol, ref) in enumerate(zip(self.policies, refs)):
            if pol is None:  # zero policy
                continue
            if pol.causal_gains is not None:
                Kz, Kw = pol.causal_gains
                self.K[i] = Kz[0]
                self.Kw[i, : Kw.shape[1]] = Kw[0]
                continue
            d = pol.design(ref)
            self.K[i] = d.K[:, 0, :] if d.K.shape[0] == N else d.K[0, 0]
            self.f[i] = d.f[:, 0]

    def controls(self, k: int, obs: np.ndarray) -> np.ndarray:
        z = obs[:, :6]
        return self.f[:, k] - np.einsum("ij,ij->i", self.K[:, k], z) - np.einsum("ij,ij->i", self.Kw, obs[:, 6:])


def _simulate(config: EnvConfig, seed: int, controllers: list[tuple[Any, str]], n_rows: list[int],
              progress: Any = None) -> list[Trajectory]:
    """Run ``sum(n_rows)`` sub-environments of one scenario in lock-step, all reset with ``seed``.

    ``controllers``: list of (handle, kind) with kind "analytic" (an :class:`_AnalyticRows`)
    or "agent" (a TrainedAgent, one row); ``n_rows[j]`` rows belong to ``controllers[j]``.
    """
    n = int(sum(n_rows))
    N = config.episode_steps
    core = BatchedEMA(config, n)
    for i in range(n):
        core.seed(i, seed)
        core.reset_env(i)
    refs = [core.reference(i)[: N + 1] for i in range(n)]
    bounds = np.cumsum([0] + list(n_rows))
    for j, (h, kind) in enumerate(controllers):
        if kind == "analytic":
            h.start(refs[bounds[j] : bounds[j + 1]])
    Z = np.empty((N + 1, n, 6))
    U = np.zeros((N, n))
    Z[0] = core.z
    T = np.full(n, N)
    reasons = [""] * n
    alive = np.ones(n, dtype=bool)
    limit = config.action_limit
    a = np.zeros(n)
    starts = np.ones(n, dtype=bool)
    tick = max(1, N // 100)
    agents = any(kind == "agent" for _, kind in controllers)
    for k in range(N):
        obs64 = core._w  # [z, r_k … r_{k+H}] in float64 (a view, not a copy)
        obs = core.observe() if agents else None
        for j, (h, kind) in enumerate(controllers):
            s = slice(bounds[j], bounds[j + 1])
            if kind == "analytic":
                a[s] = h.controls(k, obs64[s]) / limit
            else:
                act, _ = h.predict(obs[s], episode_start=starts[s])
                a[s] = np.asarray(act, dtype=np.float64).reshape(-1)
        if k == 0:
            starts[:] = False
        np.clip(a, -1.0, 1.0, out=a)
        if alive.all():
            out = core.step(a)
            U[k] = out["u"]
            Z[k + 1] = core.z
        else:
            a[~alive] = 0.0
            out = core.step(a, active=alive.copy())
            U[k] = np.where(alive, out["u"], 0.0)
            Z[k + 1] = np.where(alive[:, None], core.z, Z[k])
        ended = out["terminated"] & alive
        if ended.any():
            for i in np.flatnonzero(ended):
                T[i] = k + 1
                reasons[i] = str(out["termination_reason"][i])
            alive &= ~ended
            core.done[~alive] = True
        if progress is not None and (k + 1) % tick == 0:
            progress(tick)
        if not alive.any():
            break
    return [
        Trajectory(Z=Z[: T[i] + 1, i].copy(), U=U[: T[i], i].copy(), r=refs[i], terminated=T[i] < N,
                   reason=reasons[i])
        for i in range(n)
    ]


def episode_metrics(traj: Trajectory, config: EnvConfig) -> dict[str, float]:
    """Metrics of one episode under ``config``'s cost (module docstring), from the trajectory with
    the same cost functions the environment uses (:func:`ema_env.cost.stage_utility`)."""
    w, m = config.weights, config.model
    Z, U, r = traj.Z, traj.U, traj.r
    T = U.shape[0]
    _, e, ui, de, dd = stage_utility(w, m, Z[:-1], U, r[:T], Z[1:])
    J_tr, J_in, J_de = float(e.sum()), float(ui.sum()), float(de.sum())
    if config.terminal_cost and not traj.terminated:
        phi_track = float(terminal_cost(w, m, Z[-1], r[T]) - w.P_N[0, 0] * m.terminal_delta_d(Z[-1]) ** 2)
        J_tr += phi_track
        J_de += float(w.P_N[0, 0] * m.terminal_delta_d(Z[-1]) ** 2)
    err = Z[:, m.output_index] - r[: T + 1] if config.task == "track" else np.linalg.norm(Z[:, :5], axis=1)
    limit = config.action_limit
    return {
        "J": J_tr + J_in + J_de,
        "J_tracking": J_tr,
        "J_input": J_in,
        "J_degradation": J_de,
        "rmse": float(np.sqrt(np.mean(err**2))),
        "peak_temperature": float(Z[:, 5].max()),
        "final_temperature": float(Z[-1, 5]),
        "sum_dd2": float(np.sum(dd**2)),
        "input_energy": float(np.sum(U**2) * m.dt),
        "saturated_fraction": float(np.mean(np.abs(U) >= limit * (1 - 1e-12))) if T else 0.0,
        "ended_early": float(traj.terminated),
        "steps": float(T),
    }


# ----------------------------------------------------------------------------------- protocol
@dataclass
class PolicyEntry:
    name: str
    kind: str  # "analytic" | "agent"
    spec: Any  # analytic: (method, horizon) or None; agent: the loaded agent


def make_policies(names: Sequence[str] = (), agent_paths: Sequence[str | Path] = ()) -> list[PolicyEntry]:
    """Policy entries for analytic names (see :data:`ANALYTIC`) and agent folders."""
    out = []
    for name in names:
        if name not in ANALYTIC:
            raise ValueError(f"unknown policy {name!r}; analytic policies: {sorted(ANALYTIC)}")
        out.append(PolicyEntry(name, "analytic", ANALYTIC[name]))
    for path in agent_paths:
        from .agents import load_agent  # heavy (torch): only when agents are evaluated

        agent = load_agent(path)
        out.append(PolicyEntry(getattr(agent, "name", Path(path).name), "agent", agent))
    names_seen = [p.name for p in out]
    dup = {n for n in names_seen if names_seen.count(n) > 1}
    if dup:
        raise ValueError(f"policy names must be unique, got duplicates {sorted(dup)}")
    return out


def _dynamics_key(kwargs: dict[str, Any], seed: int) -> str:
    dyn = {k: v for k, v in kwargs.items() if k not in WEIGHT_KEYS}
    return json.dumps(dyn, sort_keys=True, default=str) + f"|{seed}"


def evaluate(
    scenarios: Sequence[Scenario],
    policies: Sequence[PolicyEntry],
    *,
    env_overrides: dict[str, Any] | None = None,
    keep_trajectories: Sequence[str] = (),
    progress: bool = False,
) -> dict[str, Any]:
    """Run every policy on every scenario; returns ``{"rows": [...], "trajectories": {...}}``.

    ``rows``: one dict per (policy, scenario) with the metrics and ``J_ratio`` (``None`` if
    ``exact`` is not among the policies). ``env_overrides`` (e.g. ``{"thermal_model": "abs"}``)
    apply to every scenario. Trajectories of the scenarios named in ``keep_trajectories`` are
    returned as ``{scenario: {policy: Trajectory}}``.
    """
    from controllers import LQTPolicy

    env_overrides = dict(env_overrides or {})
    rows: list[dict[str, Any]] = []
    kept: dict[str, dict[str, Trajectory]] = {}
    agent_cache: dict[tuple[str, str], Trajectory] = {}
    n_agents = sum(p.kind == "agent" for p in policies)
    total_steps = sum(s.env_kwargs.get("episode_steps", 3000) for s in scenarios) * (1 + n_agents)
    bar = _progress_bar(total_steps, progress)
    for sc in scenarios:
        kwargs = {**sc.env_kwargs, **env_overrides}
        config = make_config(**kwargs)
        results: dict[str, Trajectory] = {}
        analytic = [p for p in policies if p.kind == "analytic"]
        if analytic:
            probe = _ConfigEnv(config)
            pols = [None if p.spec is None else LQTPolicy(probe, method=p.spec[0], horizon=p.spec[1])
                    for p in analytic]
            trajs = _simulate(config, sc.seed, [(_AnalyticRows(pols, config), "analytic")], [len(pols)],
                              progress=bar.update if bar else None)
            results.update({p.name: t for p, t in zip(analytic, trajs)})
        for p in policies:
            if p.kind != "agent":
                continue
            agent_kwargs = {k: p.spec.env_kwargs[k] for k in AGENT_INTERFACE_KEYS if k in p.spec.env_kwargs}
            akw = {**kwargs, **agent_kwargs}
            key = (p.name, _dynamics_key(akw, sc.seed))
            if key not in agent_cache:  # the agent ignores the weights: re-cost, don't re-simulate
                aconfig = make_config(**akw)
                p.spec.check_env(aconfig)  # a clear error if the spaces differ from training
                agent_cache[key] = _simulate(aconfig, sc.seed, [(_FastAgent(p.spec), "agent")], [1],
                                             progress=bar.update if bar else None)[0]
                agent_cache[key].meta["config"] = aconfig
            traj = agent_cache[key]
            results[p.name] = Trajectory(traj.Z, traj.U, traj.r, traj.terminated, traj.reason,
                                         {"config": make_config(**akw)})
        J_exact = None
        metrics: dict[str, dict[str, float]] = {}
        for p in policies:
            t = results[p.name]
            cfg = t.meta.get("config", config)
            metrics[p.name] = episode_metrics(t, cfg)
        if "exact" in metrics:
            J_exact = metrics["exact"]["J"]
        for p in policies:
            row = {"policy": p.name, "scenario": sc.name, "group": sc.group, **metrics[p.name]}
            row["J_ratio"] = None if J_exact is None else row["J"] / J_exact
            rows.append(row)
        if sc.name in keep_trajectories:
            kept[sc.name] = results
    if bar:
        bar.close()
    return {"rows": rows, "trajectories": kept}


class _FastAgent:
    """A trained agent's deterministic policy through its numpy copy (:mod:`train.fast_actor`)."""

    def __init__(self, agent: Any) -> None:
        from .fast_actor import numpy_actor

        self.act = numpy_actor(agent)

    def predict(self, obs: np.ndarray, episode_start: Any = None, **_: Any):
        return self.act(obs), None


class _ConfigEnv:
    """The minimal env stand-in LQTPolicy needs to read a configuration (no stepping)."""

    def __init__(self, config: EnvConfig) -> None:
        self.config = config
        self.unwrapped = self
        self.reference_trajectory = None


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, unit="step", unit_scale=True, desc="evaluating", file=sys.stderr, leave=False)


# ----------------------------------------------------------------------------------- summaries
SUMMARY_METRICS = ("J_ratio", "J", "rmse", "peak_temperature", "sum_dd2", "input_energy",
                   "saturated_fraction", "ended_early")


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean of each metric per (policy, group) (the held-out group averages its 20 episodes;
    ``J_ratio`` is the mean of the per-episode ratios)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    order: list[tuple[str, str]] = []
    for r in rows:
        g = r["group"] if r["group"] == "heldout" else r["scenario"]
        key = (r["policy"], g)
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(r)
    out = []
    for key in order:
        rs = groups[key]
        s: dict[str, Any] = {"policy": key[0], "scenario": key[1], "episodes": len(rs)}
        for mname in SUMMARY_METRICS:
            vals = [r[mname] for r in rs if r[mname] is not None]
            s[mname] = float(np.mean(vals)) if vals else None
        out.append(s)
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if v == 0:
            return "0"
        a = abs(v)
        return f"{v:.4g}" if 1e-3 <= a < 1e6 else f"{v:.3e}"
    return str(v)


def print_table(summary: list[dict[str, Any]], title: str = "evaluation", file: Any = None) -> None:
    """The summary as a table on the terminal (rich when available)."""
    cols = ["policy", "scenario", *SUMMARY_METRICS]
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # pragma: no cover
        print(title, file=file)
        print("  ".join(cols), file=file)
        for s in summary:
            print("  ".join(_fmt(s[c]) for c in cols), file=file)
        return
    table = Table(title=title, show_lines=False)
    for c in cols:
        table.add_column(c, justify="left" if c in ("policy", "scenario") else "right")
    last = None
    for s in summary:
        if last is not None and s["scenario"] != last:
            table.add_section()
        last = s["scenario"]
        table.add_row(*(_fmt(s[c]) for c in cols))
    Console(file=file, width=200).print(table)


def write_results(out_dir: str | Path, result: dict[str, Any], record: dict[str, Any]) -> list[Path]:
    """``results.csv`` (one row per policy and scenario), ``summary.csv`` and ``results.json``
    (rows, summary, the command and the configuration), each written atomically."""
    out = Path(out_dir)
    rows = result["rows"]
    summary = summarise(rows)
    paths = []
    for name, data in (("results.csv", rows), ("summary.csv", summary)):
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(data[0].keys()), lineterminator="\n")
        writer.writeheader()
        for r in data:
            writer.writerow({k: ("" if v is None else repr(v) if isinstance(v, float) else v) for k, v in r.items()})
        atomic_write_text(out / name, buf.getvalue())
        paths.append(out / name)
    payload = {**record, "summary": summary, "rows": rows}
    atomic_write_text(out / "results.json", json.dumps(payload, indent=1, default=_json_default) + "\n")
    paths.append(out / "results.json")
    return paths


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return str(o)


# ----------------------------------------------------------------------------------- CLI
def parse_env_kwargs(items: Sequence[str] | None) -> dict[str, Any]:
    """``key:value`` or ``key=value`` pairs, values parsed with ``ast.literal_eval``."""
    import ast

    from .cli import CLIError

    out: dict[str, Any] = {}
    for item in items or ():
        sep = ":" if ":" in item and ("=" not in item or item.index(":") < item.index("=")) else "="
        if sep not in item:
            raise CLIError(f"--env-kwargs expects key:value pairs, got {item!r}")
        key, raw = item.split(sep, 1)
        try:
            out[key.strip()] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key.strip()] = raw
    return out


def run(args: argparse.Namespace) -> int:
    from .cli import CLIError

    try:
        scen = select_scenarios(args.suite, args.scenarios, args.horizon)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    names = list(args.policy or []) if (args.policy or args.agent) else list(ANALYTIC)
    if args.agent and "exact" not in names and not args.no_exact:
        names = ["exact", *names]
    try:
        policies = make_policies(names, args.agent or [])
        overrides = parse_env_kwargs(args.env_kwargs)
        make_config(**{**scen[0].env_kwargs, **overrides})  # validate the overrides up front
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from None
    t0 = time.perf_counter()
    result = evaluate(scen, policies, env_overrides=overrides, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    summary = summarise(result["rows"])
    print_table(summary, title=f"suite {args.suite!r}" + (f", overrides {overrides}" if overrides else ""))
    record = {
        "command": "ema-degradation " + " ".join(sys.argv[1:]) if args.command_line is None else args.command_line,
        "suite": args.suite,
        "scenarios": [s.as_dict() for s in scen],
        "policies": [p.name for p in policies],
        "env_overrides": overrides,
    }
    if args.out:
        paths = write_results(args.out, result, record)
        atomic_write_text(Path(args.out) / "timing.json", json.dumps({"wall_time_s": wall}) + "\n")
        print("wrote " + ", ".join(str(p) for p in paths))
    print(f"evaluated {len(policies)} policies on {len(scen)} scenarios in {wall:.1f} s")
    return 0


def add_evaluation_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", default="default", choices=SUITES, help="scenario suite (default: %(default)s)")
    p.add_argument("--scenarios", nargs="+", metavar="NAME",
                   help="only these scenarios or groups (e.g. fig2 heldout_sine_00)")
    p.add_argument("--horizon", type=int, metavar="N", help="cap every episode at N steps (smoke runs)")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE",
                   help="environment overrides for every scenario, e.g. thermal_model:'abs'")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        help="run policies on the evaluation suite and write CSV/JSON",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--policy", nargs="+", metavar="NAME", choices=list(ANALYTIC),
                   help=f"analytic policies (default: all of {list(ANALYTIC)})")
    p.add_argument("--agent", nargs="+", metavar="PATH", help="trained agent folders (model + VecNormalize stats)")
    p.add_argument("--no-exact", action="store_true", help="with --agent: do not add the exact LQT (no J/J_exact)")
    p.add_argument("--out", "-o", metavar="DIR", help="write results.csv, summary.csv, results.json here")
    add_evaluation_flags(p)
    p.set_defaults(func=run, command_line=None)
