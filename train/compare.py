"""``ema-degradation compare``: how do these policies trade tracking against winding wear?

Runs the analytic controllers (the exact LQT, the paper's recursion, infinite-horizon, causal
and classical variants, a zero policy) and every trained agent found in ``train/pretrained/`` on
the evaluation suite (:mod:`train.evaluation`), prints the table (``J / J_exact`` with the exact
LQT = 1, tracking RMSE, peak winding temperature, ``Σ Δd²``, input energy, saturation, early
ends), writes ``results.csv``, ``summary.csv`` and ``results.json``, and plots the load position
(with the reference) and the winding temperature, one line per policy, for one scenario of each
kind (``trajectories_<scenario>.png``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .agents import PRETRAINED_DIR, agent_thermal_model, find_agents
from .evaluation import (
    ANALYTIC,
    Trajectory,
    add_evaluation_flags,
    evaluate,
    make_policies,
    parse_env_kwargs,
    print_table,
    select_scenarios,
    write_results,
)
from .io import atomic_save, atomic_write_text

__all__ = ["split_by_thermal_model", "plot_trajectories", "register"]

#: One scenario of each kind is plotted.
PLOT_SCENARIOS = ("fig2_q1=1e8", "fig3_q1=1e8", "heldout_random_steps_00", "heldout_square_00", "heldout_sine_00")


def split_by_thermal_model(agents: list[Path], thermal_model: str) -> tuple[list[Path], list[tuple[str, str]]]:
    """The agents trained on ``thermal_model`` (their ``config.yml`` env kwargs, default
    ``"linear"``), and ``(name, thermal model)`` of the others."""
    keep, other = [], []
    for folder in agents:
        model = agent_thermal_model(folder)
        if model == thermal_model:
            keep.append(folder)
        else:
            other.append((folder.name, model))
    return keep, other


def plot_trajectories(path: Path, scenario: str, trajs: dict[str, Trajectory], dt: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    first = next(iter(trajs.values()))
    n = first.r.shape[0]
    step = max(1, n // 20000)
    t = np.arange(n)[::step] * dt
    ax1.plot(t, first.r[::step], "k--", lw=1.2, label="reference")
    for name, tr in trajs.items():
        tt = np.arange(tr.Z.shape[0])[::step] * dt
        ax1.plot(tt, tr.Z[::step, 3], lw=1.0, label=name)
        ax2.plot(tt, tr.Z[::step, 5], lw=1.0, label=name)
    ax1.set_ylabel("load position $\\theta_l$ (rad)")
    ax2.set_ylabel("winding temperature above ambient $d$ (K)")
    ax2.set_xlabel("time (s)")
    ax1.set_title(f"{scenario}: load position and winding temperature, one line per policy")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax1.legend(loc="best", fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_save(path, lambda p: fig.savefig(p, dpi=100, format="png"), suffix=".png")
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from .cli import CLIError

    t0 = time.perf_counter()
    suite_name = "quick" if args.quick else args.suite
    try:
        scen = select_scenarios(suite_name, args.scenarios, args.horizon)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    agent_dir = Path(args.agents)
    if args.no_agents:
        agents: list[Path] = []
    elif not agent_dir.is_dir() and agent_dir != PRETRAINED_DIR:
        raise CLIError(f"--agents: {agent_dir} is not a folder")
    else:
        agents = find_agents(agent_dir)
    if not agents and not args.no_agents:
        print(f"no trained agents found in {agent_dir} (train one: ema-degradation train --algo sac); "
              "comparing the analytic policies only")
    overrides = parse_env_kwargs(args.env_kwargs)
    thermal = str(overrides.get("thermal_model", "linear"))
    agents, other = split_by_thermal_model(agents, thermal)
    for name, model in other:
        print(f"skipping agent {name}: trained on thermal_model={model!r}, this comparison runs "
              f"thermal_model={thermal!r} (compare it with --env-kwargs thermal_model:{model})")
    try:
        policies = make_policies(args.policy or list(ANALYTIC), [str(a) for a in agents])
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from None
    keep = [s for s in PLOT_SCENARIOS if any(x.name == s for x in scen)] if not args.no_plots else []
    result = evaluate(scen, policies, env_overrides=overrides, keep_trajectories=keep, progress=not args.no_progress)
    from .evaluation import summarise

    summary = summarise(result["rows"])
    title = f"compare: suite {suite_name!r}" + (f", overrides {overrides}" if overrides else "")
    print_table(summary, title=title)
    out = Path(args.out)
    record = {
        "command": "ema-degradation " + " ".join(sys.argv[1:]),
        "suite": suite_name,
        "scenarios": [s.as_dict() for s in scen],
        "policies": [p.name for p in policies],
        "agents": [str(a) for a in agents],
        "env_overrides": overrides,
    }
    paths = write_results(out, result, record)
    for name in keep:
        png = out / f"trajectories_{name}.png"
        plot_trajectories(png, name, result["trajectories"][name], 0.01)
        paths.append(png)
    wall = time.perf_counter() - t0
    atomic_write_text(out / "timing.json", json.dumps({"wall_time_s": wall}) + "\n")
    print("wrote " + ", ".join(str(p) for p in paths))
    print(f"compared {len(policies)} policies on {len(scen)} scenarios in {wall:.1f} s")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("compare", help="the main job: analytic policies and trained agents, side by side",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the 'quick' suite (Fig. 2 and 5 held-out episodes)")
    p.add_argument("--policy", nargs="+", choices=list(ANALYTIC), metavar="NAME",
                   help=f"analytic policies (default: all of {list(ANALYTIC)})")
    p.add_argument("--agents", default=str(PRETRAINED_DIR), metavar="DIR",
                   help="folder of trained agents, one sub-folder each (default: train/pretrained)")
    p.add_argument("--no-agents", action="store_true", help="analytic policies only")
    p.add_argument("--no-plots", action="store_true", help="do not write trajectory plots")
    p.add_argument("--out", "-o", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    add_evaluation_flags(p)
    p.set_defaults(func=run, suite="default")
    for action in p._actions:
        if action.dest == "suite":
            action.help = "scenario suite (default: default; --quick: quick)"
