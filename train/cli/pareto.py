"""``ema-degradation pareto``: the trade-off between tracking and winding wear over ``Q1``, the
optimum's curve as the front (:mod:`train.pareto`)."""

from __future__ import annotations

import argparse
import time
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
from ..provenance import command_line, portable_path, project_version
from ..ray_cluster import check_ray_request, start_ray
from .options import OnceList, accept_negative_numbers, load_agents, parse_key_values
from .workers import add_workers_flag, print_peak_memory, resolve_workers, run_pools, timing_record

__all__ = ["register", "run"]

#: The policies drawn by default (the infinite-horizon variants and u = 0 add little to the picture).
DEFAULT_POLICIES = ("exact", "paper", "causal", "classical", "mpc")


def _positive_float(text: str) -> float:
    """A ``Q1`` of the grid: a number in ``(0, MAX_WEIGHT]`` (the env's bound of every weight)."""
    accepted = f"a positive finite number <= {MAX_WEIGHT:g} (the largest Q1 the env accepts)"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}") from None
    if not 0 < v <= MAX_WEIGHT:
        raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}")
    return v


def register(sub: Any) -> None:
    p = sub.add_parser("pareto", help="tracking vs winding wear over Q1: every policy's curve and the optimum's front",
                       description=pareto_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    accept_negative_numbers(p)  # --q1 -1e8: a value to refuse, not a flag
    p.add_argument("--q1", nargs="+", type=_positive_float, metavar="Q1", action=OnceList,
                   help="the grid of Q1 (default 1e2 … 1e10, one per decade)")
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
    p.add_argument("--out", "-o", default="results/pareto", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_workers_flag(p)
    p.add_argument("--address", metavar="ADDR",
                   help="run the grid as Ray tasks on the Ray cluster at ADDR (host:port, ray://host:port or auto; "
                        "checked before any work); the agents' folders and the optimum cache must then be on storage "
                        "the cluster shares. Default: worker processes of this machine (--workers)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.address is not None:
        if args.workers is not None:
            raise UsageError("--workers sizes the worker processes of this machine; with --address the grid runs as "
                             "Ray tasks on the cluster's CPUs: give one of them")
        check_ray_request(args.address, None)  # the address parses and a Ray head answers, before any work
    workers = resolve_workers(args.workers)
    phases = Phases()
    held = heldout_scenarios()
    if args.quick:
        if args.episodes is not None:
            raise UsageError("--quick sets the episodes; it cannot be combined with --episodes")
        episodes = [held[0], held[1], held[10], held[11], held[15]]
        grid = tuple(args.q1) if args.q1 else DEFAULT_Q1_GRID[::2]
    else:
        n = len(held) if args.episodes is None else args.episodes
        if not 1 <= n <= len(held):
            raise UsageError(f"--episodes must be in [1, {len(held)}], got {n}")
        episodes = held[:n]
        grid = tuple(args.q1) if args.q1 else DEFAULT_Q1_GRID
    grid = tuple(sorted(grid))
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
    started = start_ray(args.address, None, threads=1) if args.address is not None else False
    try:
        final, paths, points, workers = _run(args, episodes, policies, grid, overrides, configs, out, workers, phases,
                                             t0)
    finally:
        if started:
            import ray

            ray.shutdown()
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
        with phases("writing"):
            paths = write_points(stage.path, points, record)
        with phases("plots"):
            paths.append(plot_pareto(stage.path / "pareto.png", points,
                                     f"thermal_model={thermal!r}: {len(episodes)} held-out episodes, Q1 = "
                                     f"{grid[0]:g} … {grid[-1]:g}"))
        write_json(stage.path / "timing.json", timing_record(time.perf_counter() - t0, workers, phases, args.address))
        paths.append(stage.path / "timing.json")
        final = stage.commit()
    return final, paths, points, workers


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
