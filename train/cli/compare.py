"""``ema-degradation compare``: the main job, every policy side by side (:mod:`train.compare`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import train.compare as compare_module

from ..compare import compare, split_by_thermal_model
from ..errors import UsageError, user_input
from ..evaluation import make_policies, print_tables, select_scenarios, summarise
from ..evaluation.parallel import Phases
from ..evaluation.policies import POLICY_NAMES, limit_mpc
from ..evaluation.protocol import check_inputs, scenario_configs, start_warm_ups
from ..io import StagedDir, write_json
from ..provenance import command_line, portable_path, project_version
from ..rl.agents import PRETRAINED_DIR, find_agents
from .options import OnceList, add_evaluation_flags, load_agents, parse_key_values
from .workers import add_workers_flag, print_peak_memory, resolve_workers, run_pools, timing_record

__all__ = ["register", "run", "DEFAULT_MPC_STEPS", "QUICK_MPC_STEPS"]

#: By default (no --policy) the MPC runs on episodes of at most this many steps: Fig. 2 and the
#: held-out episodes, not Fig. 3's 3 × 300000 steps (about 10 min at ~0.7 ms per step here).
DEFAULT_MPC_STEPS = 30_000
#: The same for --quick: the held-out episodes only.
QUICK_MPC_STEPS = 3_000


def register(sub: Any) -> None:
    p = sub.add_parser("compare", help="the main job: analytic policies and trained agents, side by side",
                       description=compare_module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the 'quick' suite (Fig. 2 and 5 held-out episodes)")
    p.add_argument("--policy", nargs="+", choices=list(POLICY_NAMES), metavar="NAME", action=OnceList,
                   help=f"model-based policies (default: all of {list(POLICY_NAMES)}; by default the MPC runs on "
                        f"episodes of at most {DEFAULT_MPC_STEPS} steps, {QUICK_MPC_STEPS} with --quick)")
    p.add_argument("--agents", metavar="DIR",
                   help="folder of trained agents, one sub-folder each (default: train/pretrained)")
    p.add_argument("--no-agents", action="store_true", help="analytic policies only")
    p.add_argument("--no-plots", action="store_true", help="do not write trajectory plots")
    p.add_argument("--out", "-o", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--no-optimum", action="store_true", help="do not compute J* (no J/J*; J/J_exact only)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the disk cache of optima (~/.cache/ema-degradation); the optima shipped with the package are still used (ema-degradation optima check re-solves them)")
    add_workers_flag(p)
    add_evaluation_flags(p, suite_help="scenario suite (default: default; --quick: quick)")
    p.set_defaults(func=run, suite=None)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.quick and args.suite is not None:
        raise UsageError(f"--quick is the suite 'quick'; it cannot be combined with --suite {args.suite}")
    if args.no_agents and args.agents is not None:
        raise UsageError("--no-agents and --agents exclude each other")
    suite_name = "quick" if args.quick else (args.suite or "default")
    workers = resolve_workers(args.workers)
    phases = Phases()
    with user_input("--scenarios"):
        scen = select_scenarios(suite_name, args.scenarios, args.horizon)
    overrides = parse_key_values(args.env_kwargs, "--env-kwargs")
    with user_input("--env-kwargs"), phases("configs"):
        configs = scenario_configs(scen, overrides)  # each scenario's, built once for the whole run
    thermal, observation = configs[0].model.thermal_model, configs[0].observation
    agent_dir = Path(args.agents) if args.agents is not None else PRETRAINED_DIR
    agents: list[Path] = []
    if not args.no_agents:
        if args.agents is not None and not agent_dir.is_dir():
            raise UsageError(f"--agents: {agent_dir} is not a folder")
        agents = find_agents(agent_dir)
        if not agents:
            print(f"no trained agents found in {agent_dir} (train one: ema-degradation train --algo sac); "
                  "comparing the analytic policies only")
    with user_input("--agents"):
        agents, other = split_by_thermal_model(agents, thermal, observation)
    names = args.policy or list(POLICY_NAMES)
    for name, task in other:
        print(f"skipping agent {name}: trained with {task}, this comparison runs thermal_model:{thermal} "
              f"observation:{observation} (compare it with --env-kwargs {task})")
    out = Path(args.out)
    inputs = [*agents, *([agent_dir] if args.agents is not None else [])]
    with StagedDir(args.out, "--out", command="compare", inputs=inputs) as stage:
        with run_pools(workers, args.no_cache) as (executor, pool):
            # the workers compile the kernels while this process loads the agents (torch: seconds)
            warm = start_warm_ups(executor, scen, make_policies(names, []), overrides, networks=bool(agents),
                                  optimum=not args.no_optimum, configs=configs)
            with user_input("--agents"), phases("agents_loaded"):
                policies = make_policies(names, load_agents(agents))
            if not args.policy:  # by default the MPC (one QP per step, ~0.7 ms) runs on the shorter episodes
                limit_mpc(policies, QUICK_MPC_STEPS if args.quick else DEFAULT_MPC_STEPS)
            with user_input("--env-kwargs"), phases("configs"):
                run_configs = check_inputs(scen, policies, overrides, configs)
            record = {
                "command": command_line(), "version": project_version(),
                "suite": suite_name,
                "scenarios": [s.as_dict() for s in scen],
                "policies": [p.name for p in policies],
                "agents": [portable_path(a, out) for a in agents],
                "agent_runs": {p.name: p.spec.run_name for p in policies if p.kind == "agent"},
                "env_overrides": overrides,
            }
            result, paths = compare(scen, policies, stage.path, record, env_overrides=overrides,
                                    plots=not args.no_plots, progress=not args.no_progress,
                                    optimum=not args.no_optimum, optimum_pool=pool, configs=run_configs,
                                    executor=executor, phases=phases, warm_ups=warm)
        # again, now that the workers have ended (their peak memory), with the whole command's time
        write_json(stage.path / "timing.json", timing_record(time.perf_counter() - t0, workers, phases))
        final = stage.commit()
    title = f"compare: suite {suite_name!r}" + (f", overrides {overrides}" if overrides else "")
    print_tables(summarise(result["rows"]), result["rows"], title=title, per_scenario=args.per_scenario)
    print("wrote " + ", ".join(str(final / p.name) for p in paths))
    print_peak_memory("compare")
    print(f"compared {len(policies)} policies on {len(scen)} scenarios in {time.perf_counter() - t0:.1f} s"
          f" ({workers} worker{'s' if workers > 1 else ''})")
    return 0
