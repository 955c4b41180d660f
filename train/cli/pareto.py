"""``ema-degradation pareto``: the trade-off between tracking and winding wear over ``Q1``, the
optimum's curve as the front (:mod:`train.pareto`); with ``--objective ageing``, tracking against
insulation ageing, the ageing-optimal front over ``Q_life`` beside the paper's proxy over ``Q1``
(:mod:`train.pareto_ageing`)."""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import train.pareto as pareto_module
from ema_env.validate import MAX_WEIGHT

from ..errors import UsageError, user_input
from ..evaluation.parallel import Phases
from ..evaluation.policies import POLICY_NAMES, make_policies
from ..evaluation.protocol import check_inputs
from ..evaluation.scenarios import heldout_scenarios
from ..io import StagedDir, write_json
from ..pareto import DEFAULT_Q1_GRID, pareto_points, pareto_scenarios, plot_pareto, write_points
from ..pareto_ageing import GROUPS as AGEING_GROUPS
from ..provenance import command_line, portable_path, project_version
from ..ray_cluster import check_ray_request, start_ray
from .options import OnceList, accept_negative_numbers, load_agents, parse_key_values
from .workers import add_workers_flag, print_peak_memory, resolve_workers, run_pools, timing_record

__all__ = ["register", "run"]

#: The policies drawn by default (the infinite-horizon variants and u = 0 add little to the picture).
DEFAULT_POLICIES = ("exact", "paper", "causal", "classical", "mpc")


def _weight_value(name: str) -> Callable[[str], float]:
    """The type of a grid flag of weight ``name``: a number in ``(0, MAX_WEIGHT]`` (the env's bound
    of every weight)."""
    accepted = f"a positive finite number <= {MAX_WEIGHT:g} (the largest {name} the env accepts)"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}") from None
        if not 0 < v <= MAX_WEIGHT:
            raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}")
        return v

    parse.__name__ = name  # argparse names the type in its message
    return parse


#: A ``Q1`` of the grid.
_positive_float = _weight_value("Q1")


def register(sub: Any) -> None:
    p = sub.add_parser("pareto", help="tracking vs winding wear over Q1: every policy's curve and the optimum's front",
                       description=pareto_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    accept_negative_numbers(p)  # --q1 -1e8: a value to refuse, not a flag
    p.add_argument("--objective", choices=("proxy", "ageing"), default="proxy",
                   help="proxy (default): tracking against the paper's Σ Δd² over Q1; ageing: tracking against "
                        "insulation ageing, the ageing-optimal front over Q_life beside the proxy's policies over "
                        "Q1, on Fig. 3 and the held-out episodes")
    p.add_argument("--q1", nargs="+", type=_positive_float, metavar="Q1", action=OnceList,
                   help="the grid of Q1 (default 1e2 … 1e10, one per decade)")
    p.add_argument("--q-life", nargs="+", type=_weight_value("Q_life"), metavar="Q_LIFE", action=OnceList,
                   help="with --objective ageing: the grid of Q_life, 1/s, of every group (default "
                        "1, 3, 10, … 1e3 on fig3, 1e3 … 1e7 on heldout)")
    p.add_argument("--groups", nargs="+", choices=list(AGEING_GROUPS), metavar="GROUP", action=OnceList,
                   help=f"with --objective ageing: the scenario groups (default: {' '.join(AGEING_GROUPS)}; "
                        "heldout only with --quick)")
    p.add_argument("--policy", nargs="+", choices=list(POLICY_NAMES), metavar="NAME", action=OnceList,
                   help=f"model-based policies (default: {' '.join(DEFAULT_POLICIES)}; choices {list(POLICY_NAMES)})")
    p.add_argument("--agent", nargs="+", metavar="PATH", action=OnceList,
                   help="trained agent folders, drawn beside them")
    p.add_argument("--episodes", type=int, metavar="N", help="the first N held-out episodes (default all 20)")
    p.add_argument("--quick", action="store_true",
                   help="5 held-out episodes (2 random steps, 2 square, 1 sine) and Q1 every second decade")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", action=OnceList,
                   help="environment overrides, e.g. thermal_model:abs")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the disk cache of optima (~/.cache/ema-degradation); the optima shipped with the package are still used (ema-degradation optima check re-solves them)")
    p.add_argument("--out", "-o", metavar="DIR",
                   help="output folder (default: results/pareto, results/pareto_ageing with --objective ageing)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_workers_flag(p)
    p.add_argument("--address", metavar="ADDR",
                   help="run the grid as Ray tasks on the Ray cluster at ADDR (host:port, ray://host:port or auto; "
                        "checked before any work); the agents' folders and the optimum cache must then be on storage "
                        "the cluster shares. Default: worker processes of this machine (--workers)")
    p.set_defaults(func=run)


def _workers(args: argparse.Namespace) -> int:
    """The workers of the run: ``--workers`` on this machine, or (``--address``) the Ray cluster's,
    whose address must parse and answer before any work.

    Raises:
        UsageError: ``--workers`` with ``--address``, or an address no Ray head answers at.
    """
    if args.address is not None:
        if args.workers is not None:
            raise UsageError("--workers sizes the worker processes of this machine; with --address the grid runs as "
                             "Ray tasks on the cluster's CPUs: give one of them")
        check_ray_request(args.address, None)  # the address parses and a Ray head answers, before any work
    return resolve_workers(args.workers)


def _heldout(args: argparse.Namespace) -> list[Any]:
    """The held-out episodes of the run: ``--quick``'s five, or the first ``--episodes`` (all 20).

    Raises:
        UsageError: ``--quick`` with ``--episodes``, or ``--episodes`` out of range.
    """
    held = heldout_scenarios()
    if args.quick:
        if args.episodes is not None:
            raise UsageError("--quick sets the episodes; it cannot be combined with --episodes")
        return [held[0], held[1], held[10], held[11], held[15]]
    n = len(held) if args.episodes is None else args.episodes
    if not 1 <= n <= len(held):
        raise UsageError(f"--episodes must be in [1, {len(held)}], got {n}")
    return held[:n]


def _grid(given: Any, default: tuple[float, ...], quick: bool) -> tuple[float, ...]:
    """A grid of weights, sorted: the values given, else the default (every second value with ``--quick``)."""
    return tuple(sorted(given if given else (default[::2] if quick else default)))


@contextlib.contextmanager
def _ray_session(args: argparse.Namespace) -> Iterator[None]:
    """Connected to the Ray cluster of ``--address`` (if given) while the grid runs; shut down after."""
    started = start_ray(args.address, None, threads=1) if args.address is not None else False
    try:
        yield
    finally:
        if started:
            import ray

            ray.shutdown()


def run(args: argparse.Namespace) -> int:
    if args.objective == "ageing":
        return _run_ageing(args)
    for flag, value in (("--q-life", args.q_life), ("--groups", args.groups)):
        if value is not None:
            raise UsageError(f"{flag} applies to --objective ageing only (the proxy's grid is --q1)")
    if args.out is None:
        args.out = "results/pareto"
    t0 = time.perf_counter()
    workers = _workers(args)
    phases = Phases()
    episodes = _heldout(args)
    grid = _grid(args.q1, DEFAULT_Q1_GRID, args.quick)
    overrides = parse_key_values(args.env_kwargs, "--env-kwargs")
    if "Q1" in overrides:
        raise UsageError("--env-kwargs: Q1 is what the grid varies; give it with --q1")
    names = list(args.policy or DEFAULT_POLICIES)
    if "exact" not in names:
        names.insert(0, "exact")  # the optimum of the linear model (and J/J_exact)
    with user_input("--agent"), phases("agents_loaded"):
        policies = make_policies(names, load_agents(args.agent or []))
    with user_input("--env-kwargs"), phases("configs"):
        configs = check_inputs(pareto_scenarios(episodes, grid), policies, overrides)
    out = Path(args.out)
    with _ray_session(args):
        final, paths, points, workers = _run(args, episodes, policies, grid, overrides, configs, out, workers, phases,
                                             t0)
    _print(points)
    for p in points:
        for miss in p.get("not_certified", []):
            print(f"pareto: no certified optimum for {miss['scenario']} ({miss['reason']}): J / J* undefined at "
                  f"Q1 = {p['Q1']:g}")
    print("wrote " + ", ".join(str(final / p.name) for p in paths))
    print_peak_memory("pareto")
    where = f"Ray at {args.address}, {workers} CPUs" if args.address else f"{workers} worker{'s' if workers > 1 else ''}"
    print(f"pareto: {len(policies)} policies × {len(grid)} values of Q1 on {len(episodes)} episodes in "
          f"{time.perf_counter() - t0:.1f} s ({where})")
    return 0


def _run(args: argparse.Namespace, episodes: list[Any], policies: list[Any], grid: tuple[float, ...],
         overrides: dict[str, Any], configs: Any, out: Path, workers: int, phases: Phases,
         t0: float) -> tuple[Path, list[Path], list[dict[str, Any]], int]:
    """The grid's points and files (in the staged output folder, committed); returns the final
    folder, the files, the points and the workers (the Ray cluster's CPUs with ``--address``)."""
    with StagedDir(args.out, "--out", command="pareto", inputs=args.agent or []) as stage:
        with run_pools(workers, args.no_cache, ray=args.address is not None) as (executor, pool):
            if executor is not None:
                workers = executor.workers
            points = pareto_points(episodes, policies, grid, env_overrides=overrides, optimum_pool=pool,
                                   progress=not args.no_progress, configs=configs, executor=executor, phases=phases)
        thermal = overrides.get("thermal_model", "linear")
        record = {"command": command_line(), "version": project_version(), "q1_grid": list(grid), "episodes": [s.as_dict() for s in episodes],
                  "policies": [p.name for p in policies], "env_overrides": overrides,
                  "agents": [portable_path(p.spec.path, out) for p in policies if p.kind == "agent"],
                  "agent_runs": {p.name: p.spec.run_name for p in policies if p.kind == "agent"}}
        title = f"thermal_model={thermal!r}: {len(episodes)} held-out episodes, Q1 = {grid[0]:g} … {grid[-1]:g}"
        final, paths = _finish(stage, phases, lambda: write_points(stage.path, points, record),
                               lambda: plot_pareto(stage.path / "pareto.png", points, title), t0, workers, args.address)
    return final, paths, points, workers


def _finish(stage: StagedDir, phases: Phases, write: Callable[[], list[Path]], plot: Callable[[], Path], t0: float,
            workers: int, address: str | None) -> tuple[Path, list[Path]]:
    """The end of a pareto run: its files written (``write``) and plotted (``plot``), each phase
    timed, ``timing.json``, the staged folder committed; returns the final folder and the files."""
    with phases("writing"):
        paths = write()
    with phases("plots"):
        paths.append(plot())
    write_json(stage.path / "timing.json", timing_record(time.perf_counter() - t0, workers, phases, address))
    paths.append(stage.path / "timing.json")
    return stage.commit(), paths


def _print(points: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    from ..evaluation.results import fmt

    table = Table(title="J / J* per Q1 (the optimum's front = 1; its rows show the plan's UB / LB)")
    qs = list(dict.fromkeys(p["Q1"] for p in points))
    table.add_column("policy")
    for q in qs:
        table.add_column(f"{q:g}", justify="right")
    for name in dict.fromkeys(p["policy"] for p in points):
        by_q = {p["Q1"]: p for p in points if p["policy"] == name}
        table.add_row(name, *(fmt(by_q[q]["J_ratio"]) if q in by_q else "" for q in qs))
    Console(width=220).print(table)


# ----------------------------------------------------------------------------- --objective ageing
def _ageing_inputs(args: argparse.Namespace) -> tuple[dict[str, list[Any]], tuple[float, ...],
                                                      dict[str, tuple[float, ...]]]:
    """The groups' episodes, the grid of ``Q1`` and each group's grid of ``Q_life`` of
    ``--objective ageing``, checked.

    Raises:
        UsageError: a flag that does not apply, or a bad value (named).
    """
    from ..pareto_ageing import DEFAULT_Q_LIFE_GRIDS, fig3_episode, q_life_scenarios

    for flag, value in (("--policy", args.policy), ("--agent", args.agent)):
        if value is not None:
            raise UsageError(f"{flag} does not apply to --objective ageing: its series are fixed (the optimum and the "
                             "MPC over Q_life, the exact LQT and the paper's recursion over Q1, the classical tracker)")
    episodes = _heldout(args)
    q1 = _grid(args.q1, DEFAULT_Q1_GRID, args.quick)
    names = args.groups or (["heldout"] if args.quick else list(AGEING_GROUPS))
    pareto_scenarios(episodes[:1], q1)  # two values under one name: refused naming --q1
    groups = {g: [fig3_episode()] if g == "fig3" else episodes for g in AGEING_GROUPS if g in names}
    grids = {g: _grid(args.q_life, DEFAULT_Q_LIFE_GRIDS[g], args.quick) for g in groups}
    for grid in grids.values():
        q_life_scenarios(episodes[:1], grid)  # … naming --q-life
    return groups, q1, grids


def _run_ageing(args: argparse.Namespace) -> int:
    """``pareto --objective ageing``: every input checked before any work, then the run."""
    from ..pareto_ageing import plan_run

    t0 = time.perf_counter()
    workers = _workers(args)
    phases = Phases()
    groups, q1, q_life = _ageing_inputs(args)
    overrides = parse_key_values(args.env_kwargs, "--env-kwargs")
    for key, flag in (("Q1", "--q1"), ("Q_life", "--q-life")):
        if key in overrides:
            raise UsageError(f"--env-kwargs: {key} is what the grids vary; give it with {flag}")
    with user_input("--env-kwargs"), phases("configs"):
        run = plan_run(groups, q1, q_life, overrides)
    args.out = args.out or "results/pareto_ageing"
    with _ray_session(args):
        final, paths, points, workers = _ageing_files(args, run, workers, phases, t0)
    _print_ageing(points)
    for p in points:
        for miss in p.get("not_certified", []):
            print(f"pareto: no certified optimum for {miss['scenario']} ({miss['reason']})")
    for g in dict.fromkeys(p["group"] for p in points):
        excluded = next(p["excluded"] for p in points if p["group"] == g)
        if excluded:
            print(f"pareto: {g}: {', '.join(excluded)} left out of every series (an optimum without a plan)")
    print("wrote " + ", ".join(str(final / p.name) for p in paths))
    print_peak_memory("pareto")
    where = f"Ray at {args.address}, {workers} CPUs" if args.address else f"{workers} worker{'s' if workers > 1 else ''}"
    on = ", ".join(f"{g} ({len(e)} episode{'s' if len(e) > 1 else ''})" for g, e in groups.items())
    n_life = sorted({len(g) for g in q_life.values()})
    print(f"pareto: the ageing front ({'/'.join(map(str, n_life))} values of Q_life) and the proxy ({len(q1)} values of Q1) on {on} "
          f"in {time.perf_counter() - t0:.1f} s ({where})")
    return 0


def _ageing_files(args: argparse.Namespace, run: Any, workers: int, phases: Phases,
                  t0: float) -> tuple[Path, list[Path], list[dict[str, Any]], int]:
    """The points and files of ``--objective ageing`` (in the staged output folder, committed)."""
    from ..pareto_ageing import ageing_points, plot_ageing
    from ..pareto_ageing import write_points as write_ageing

    with StagedDir(args.out, "--out", command="pareto") as stage:
        with run_pools(workers, args.no_cache, ray=args.address is not None) as (executor, pool):
            if executor is not None:
                workers = executor.workers
            points = ageing_points(run, optimum_pool=pool, progress=not args.no_progress, executor=executor,
                                   phases=phases)
        thermal = run.env_overrides.get("thermal_model", "linear")
        record = {"command": command_line(), "version": project_version(), "objective": "ageing",
                  "q1_grid": list(run.q1_grid), "q_life_grid": {g: list(v) for g, v in run.q_life_grids.items()},
                  "groups": {g: [s.as_dict() for s in eps] for g, eps in run.groups.items()},
                  "env_overrides": run.env_overrides, "insulation": {"class": "F", "ambient_C": 40.0,
                                                                      "rated_life_h": 20_000.0}}
        title = (f"thermal_model={thermal!r}: tracking against insulation ageing\nthe ageing-optimal front over "
                 f"Q_life = {min(map(min, run.q_life_grids.values())):g} … {max(map(max, run.q_life_grids.values())):g}, "
                 f"the proxy over Q1 = {run.q1_grid[0]:g} … {run.q1_grid[-1]:g}")
        final, paths = _finish(stage, phases, lambda: write_ageing(stage.path, points, record),
                               lambda: plot_ageing(stage.path / "pareto_ageing.png", points, title), t0, workers,
                               args.address)
    return final, paths, points, workers


def _print_ageing(points: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    from ..evaluation.results import fmt
    from ..pareto_ageing import proxy_excess

    table = Table(title="the proxy's extra ageing at equal tracking (front: the ageing-optimal controller)")
    for col in ("group", "policy", "Q1", "tracking + input", "ageing (s)", "front's (s)", "× front",
                "extra h of rated life / 1000 h"):
        table.add_column(col, justify="left" if col in ("group", "policy") else "right")
    for e in proxy_excess(points):
        table.add_row(e["group"], e["policy"], f"{e['Q1']:g}", fmt(e["tracking_input"]), fmt(e["ageing"]),
                      fmt(e["front_ageing"]), fmt(e["excess_ratio"]), fmt(e["excess_hours_per_1000h"]))
    Console(width=220).print(table)
