"""``ema-degradation evaluate``: run policies on the evaluation suite and write CSV/JSON."""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path
from typing import Any

from ..errors import user_input
from ..evaluation import (
    evaluate,
    make_policies,
    print_tables,
    select_scenarios,
    summarise,
    write_results,
)
from ..evaluation.parallel import Phases
from ..evaluation.policies import POLICY_NAMES, limit_mpc
from ..evaluation.protocol import check_inputs
from ..io import StagedDir, write_json
from ..provenance import command_line, portable_path, project_version
from .compare import DEFAULT_MPC_STEPS
from .options import OnceList, add_evaluation_flags, load_agents, parse_key_values
from .workers import add_workers_flag, print_peak_memory, resolve_workers, run_pools, timing_record

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    import train.evaluation

    p = sub.add_parser("evaluate", help="run policies on the evaluation suite and write CSV/JSON",
                       description=train.evaluation.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", nargs="+", metavar="NAME", choices=list(POLICY_NAMES), action=OnceList,
                   help=f"model-based policies (default: all of {list(POLICY_NAMES)})")
    p.add_argument("--agent", nargs="+", metavar="PATH", action=OnceList,
                   help="trained agent folders (model + VecNormalize stats)")
    p.add_argument("--no-exact", action="store_true", help="with --agent: do not add the exact LQT (no J/J_exact)")
    p.add_argument("--out", "-o", metavar="DIR", help="write results.csv, summary.csv, results.json here")
    p.add_argument("--no-optimum", action="store_true", help="do not compute J* (no J/J*; J/J_exact only)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the disk cache of optima (~/.cache/ema-degradation); the optima shipped with the package are still used (ema-degradation optima check re-solves them)")
    add_workers_flag(p)
    add_evaluation_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    workers = resolve_workers(args.workers)
    phases = Phases()
    with user_input("--scenarios"):
        scen = select_scenarios(args.suite, args.scenarios, args.horizon)
    overrides = parse_key_values(args.env_kwargs, "--env-kwargs")
    names = list(args.policy or []) if (args.policy or args.agent) else list(POLICY_NAMES)
    if args.agent and "exact" not in names and not args.no_exact:
        names = ["exact", *names]
    with user_input("--agent"), phases("agents_loaded"):
        policies = make_policies(names, load_agents(args.agent or []))
    if not args.policy:  # by default the MPC runs on the shorter episodes (as in compare)
        limit_mpc(policies, DEFAULT_MPC_STEPS)
    with user_input("--env-kwargs"), phases("configs"):
        configs = check_inputs(scen, policies, overrides)
    stage = StagedDir(args.out, "--out", command="evaluate", inputs=args.agent or []) if args.out is not None else None
    with stage if stage is not None else contextlib.nullcontext():
        t0 = time.perf_counter()
        with run_pools(workers, args.no_cache) as (executor, pool):
            result = evaluate(scen, policies, env_overrides=overrides, progress=not args.no_progress,
                              optimum=not args.no_optimum, optimum_pool=pool, configs=configs, executor=executor,
                              phases=phases)
        wall = time.perf_counter() - t0
        summary = summarise(result["rows"])
        print_tables(summary, result["rows"], title=f"suite {args.suite!r}" + (f", overrides {overrides}" if overrides
                                                                             else ""), per_scenario=args.per_scenario)
        if stage is not None:
            record = {
                "command": command_line(), "version": project_version(),
                "suite": args.suite,
                "scenarios": [s.as_dict() for s in scen],
                "policies": [p.name for p in policies],
                "agents": [portable_path(p.spec.path, Path(args.out)) for p in policies if p.kind == "agent"],
                "agent_runs": {p.name: p.spec.run_name for p in policies if p.kind == "agent"},
                "env_overrides": overrides,
            }
            with phases("writing"):
                paths = write_results(stage.path, result, record)
            timing = timing_record(time.perf_counter() - t_start, workers, phases)
            write_json(stage.path / "timing.json", {**timing, "evaluation_wall_time_s": wall})
            out = stage.commit()
            print("wrote " + ", ".join(str(out / p.name) for p in paths))
    print_peak_memory("evaluate")
    print(f"evaluated {len(policies)} policies on {len(scen)} scenarios in {wall:.1f} s"
          f" ({workers} worker{'s' if workers > 1 else ''})")
    return 0
