"""Rewrite the generated tables of README.md, docs/*.md and train/pretrained/README.md from the
committed outputs.

Each table sits between two markers::

    <!-- BEGIN generated: NAME -->
    ...
    <!-- END generated: NAME -->

and is produced by the function ``BLOCKS[NAME]``, which reads named files under ``docs/results/``
(the outputs of ``ema-degradation compare``, ``pareto``, ``report`` and ``bench --json`` committed
with the project) or the shipped agents' ``config.yml`` and ``best.json`` in ``train/pretrained/``.
The prose around the markers is hand-written.

Usage::

    python docs/build.py            # rewrite every generated block
    python docs/build.py --check    # exit 1 and name every block that differs from its files
    python docs/build.py --root DIR # the same on a copy of the project at DIR

Only the standard library, and PyYAML for the agents' ``config.yml``: the tables are plain Markdown.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

RESULTS = Path("docs/results")
MARKER = re.compile(r"(<!-- BEGIN generated: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- END generated: (?P=name) -->)",
                    re.DOTALL)


class BlockError(Exception):
    """A block that cannot be produced: an unknown name, or a missing or malformed results file."""


# ----------------------------------------------------------------------------------- formatting


def fmt(v: Any) -> str:
    """A number as ``ema-degradation`` prints it: 4 significant digits, scientific outside
    [1e-3, 1e6); ``–`` for a missing value."""
    if v is None or v == "":
        return "–"
    if isinstance(v, str):
        v = float(v)
    if v == 0:
        return "0"
    return f"{v:.4g}" if 1e-3 <= abs(v) < 1e6 else f"{v:.3e}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]], right_from: int = 1) -> str:
    """A Markdown table; columns from ``right_from`` on are right-aligned."""
    align = ["---" if i < right_from else "---:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def iqm_cell(stat: dict[str, Any] | None) -> str:
    """``IQM [95 % CI]`` of a report's statistic (``–`` if absent)."""
    if not stat or stat.get("iqm") is None:
        return "–"
    lo, hi = stat.get("iqm_ci95") or (None, None)
    return f"{fmt(stat['iqm'])} [{fmt(lo)}, {fmt(hi)}]"


# ----------------------------------------------------------------------------------- reading


def read_json(root: Path, rel: str) -> Any:
    path = root / RESULTS / rel
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BlockError(f"missing {RESULTS / rel}") from None
    except json.JSONDecodeError as exc:
        raise BlockError(f"{RESULTS / rel} is not JSON: {exc}") from None


def read_summary(root: Path, folder: str) -> list[dict[str, str]]:
    path = root / RESULTS / folder / "summary.csv"
    try:
        with path.open(newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except FileNotFoundError:
        raise BlockError(f"missing {RESULTS / folder / 'summary.csv'}") from None


# ----------------------------------------------------------------------------------- compare


def _wide(summary: list[dict[str, str]], cell: Callable[[dict[str, str]], str]) -> str:
    """One row per policy, one column per scenario (the layout ``compare`` prints)."""
    policies = list(dict.fromkeys(s["policy"] for s in summary))
    scenarios = list(dict.fromkeys(s["scenario"] for s in summary))
    by = {(s["policy"], s["scenario"]): s for s in summary}
    rows = [[f"`{p}`", *(cell(by[p, g]) if (p, g) in by else "" for g in scenarios)] for p in policies]
    return table(["policy", *scenarios], rows)


def _na(s: dict[str, str], text: str) -> str:
    return "n/a" if s["episodes"] in ("0", "") else text


def compare_ratio(folder: str, column: str = "J_ratio") -> Callable[[Path], str]:
    def block(root: Path) -> str:
        return _wide(read_summary(root, folder), lambda s: _na(s, fmt(s[column])))
    block.__doc__ = f"{column} per policy and scenario, from {RESULTS / folder / 'summary.csv'}."
    return block


def compare_rmse(folder: str) -> Callable[[Path], str]:
    def block(root: Path) -> str:
        return _wide(read_summary(root, folder),
                     lambda s: _na(s, f"{fmt(s['rmse'])} / {fmt(s['peak_temperature'])}"))
    block.__doc__ = f"tracking RMSE / peak temperature, from {RESULTS / folder / 'summary.csv'}."
    return block


def fig3_claims(root: Path) -> str:
    """Peak winding temperature and tracking RMSE of the paper's recursion and the exact LQT on the
    paper's Fig. 3 scenarios, from docs/results/compare_linear/summary.csv."""
    summary = read_summary(root, "compare_linear")
    rows = [[f"`{s['policy']}`", s["scenario"], fmt(s["peak_temperature"]), fmt(s["rmse"]), fmt(s["sum_dd2"])]
            for s in summary if s["scenario"].startswith("fig3") and s["policy"] in ("paper", "exact")]
    rows.sort(key=lambda r: (r[0] != "`paper`", r[1]))
    return table(["policy", "scenario", "peak T (K)", "tracking RMSE (rad)", "Σ Δd² (K²)"], rows, right_from=2)


def compare_commands(root: Path) -> str:
    """The command and wall time of each committed ``compare`` output (results.json, timing.json)."""
    rows = []
    for folder in sorted(p.name for p in (root / RESULTS).glob("compare_*") if p.is_dir()):
        rec = read_json(root, f"{folder}/results.json")
        wall = read_json(root, f"{folder}/timing.json").get("wall_time_s")
        n_agents = len(rec.get("agents") or [])
        n_policies = len(rec.get("policies") or [])
        rows.append([f"`{RESULTS / folder}/`", f"`{rec['command']}`", str(n_policies - n_agents),
                     str(n_agents), fmt(wall)])
    return table(["output", "command", "analytic policies", "agents", "wall time (s)"], rows, right_from=2)


# ----------------------------------------------------------------------------------- pareto


def _q1(q: float) -> str:
    """``1e8`` for 1e8 (the scenario names' notation)."""
    return f"{q:.0e}".replace("e+0", "e").replace("e+", "e")


def pareto_ratio(folder: str) -> Callable[[Path], str]:
    def block(root: Path) -> str:
        rec = read_json(root, f"{folder}/pareto.json")
        grid = rec["q1_grid"]
        by = {(p["policy"], p["Q1"]): p for p in rec["points"]}
        policies = list(dict.fromkeys(p["policy"] for p in rec["points"]))
        rows = [[f"`{p}`", *(fmt(by[p, q]["J_ratio"]) if (p, q) in by else "" for q in grid)] for p in policies]
        header = ["policy \\ Q1", *(_q1(q) for q in grid)]
        return f"`{rec['command']}`\n\n" + table(header, rows)
    block.__doc__ = f"held-out J / J* per policy and Q1, from {RESULTS / folder / 'pareto.json'}."
    return block


def _ageing_excess(rec: dict[str, Any], group: str, policy: str, q1: float) -> dict[str, Any] | None:
    return next((e for e in rec["excess"] if e["group"] == group and e["policy"] == policy and e["Q1"] == q1), None)


def _times(v: Any) -> str:
    return "–" if v is None else f"{fmt(v)} ×"


def pareto_ageing(folder: str) -> Callable[[Path], str]:
    def block(root: Path) -> str:
        rec = read_json(root, f"{folder}/pareto_ageing.json")
        groups = list(rec["groups"])
        header = ["Q1", *(f"{g}: {c}" for g in groups for c in ("exact LQT's ageing ÷ the front's",
                                                                 "extra h of rated life / 1000 h"))]
        rows = []
        for q in rec["q1_grid"]:
            cells = []
            for g in groups:
                e = _ageing_excess(rec, g, "exact", q)
                cells += ["–", "–"] if e is None else [_times(e["excess_ratio"]), fmt(e["excess_hours_per_1000h"])]
            rows.append([_q1(q), *cells])
        return f"`{rec['command']}`\n\n" + table(header, rows)
    block.__doc__ = f"the proxy's excess ageing per Q1 and group, from {RESULTS / folder / 'pareto_ageing.json'}."
    return block


def pareto_ageing_facts(folder: str) -> Callable[[Path], str]:
    def block(root: Path) -> str:
        rec = read_json(root, f"{folder}/pareto_ageing.json")
        lines = [f"`{rec['command']}`\n"]
        for group, episodes in rec["groups"].items():
            pts = [p for p in rec["points"] if p["group"] == group]
            classical = next((p for p in pts if p["series"] == "classical"), None)
            if classical is None:
                raise BlockError(f"{folder}: no classical point on {group}")
            out = classical.get("excluded") or []
            facts = [f"episodes in every series: {classical['episodes']} of {len(episodes)}"
                     + (f" (left out: {', '.join(out)}: the solver found no plan for one of their optima)" if out else "")]
            facts.append(f"the classical tracker: the winding's peak {fmt(classical['peak_temperature'])} K above "
                         f"ambient, its ageing {fmt(classical['ageing'])} s at ambient per episode of "
                         f"{fmt(classical['duration_s'])} s, {fmt(classical['life_hours_per_1000h'])} h of rated life "
                         "per 1000 h of operation")
            loose = [(p["value"], len(p["not_certified"])) for p in pts if p["series"] == "optimum"
                     and p.get("not_certified")]
            if loose:
                facts.append("optima whose gap stayed above the tolerance (their plans stay on the front, "
                             "`not_certified` in the JSON): " + ", ".join(
                                 f"{n} at `Q_life = {q:.0e}`".replace("e+0", "e") for q, n in loose))
            front = [p["ageing"] for p in pts if p["series"] == "optimum" and p["ageing"] is not None]
            if front:
                facts.append(f"the front's ageing over its `Q_life` grid: {fmt(max(front))} to {fmt(min(front))} s "
                             "at ambient")
            for policy, label in (("exact", "the exact LQT"), ("paper", "the paper's recursion")):
                ex = [(e["Q1"], e["excess_ratio"]) for e in rec["excess"] if e["group"] == group
                      and e["policy"] == policy and e["excess_ratio"] is not None]
                if ex:
                    facts.append(f"{label}'s ageing over the front's at equal tracking: {fmt(min(v for _, v in ex))} × to "
                                 f"{fmt(max(v for _, v in ex))} × (`Q1` {_q1(min(q for q, _ in ex))} to "
                                 f"{_q1(max(q for q, _ in ex))}, where the front spans it)")
            hours = [e["excess_hours_per_1000h"] for e in rec["excess"] if e["group"] == group
                     and e["excess_hours_per_1000h"] is not None]
            if hours:
                facts.append(f"the proxy's largest excess: {fmt(max(hours))} h of rated life per 1000 h of operation")
            mpc = sorted((p["value"], p["J_ratio"]) for p in pts if p["series"] == "mpc" and p["J_ratio"] is not None)
            if mpc:
                facts.append("the MPC planning with the ageing, `J / J*` at `Q_life` "
                             + ", ".join(f"{q:.0e}".replace("e+0", "e") + f": {fmt(j)}" for q, j in mpc))
            lines.append(f"{group}:\n\n" + "".join(f"- {f}\n" for f in facts))
        return "\n".join(lines)
    block.__doc__ = (f"what the ageing front of {RESULTS / folder / 'pareto_ageing.json'} measured, per group: its "
                     "episodes, the classical tracker, the front's span, the proxy's excess, the MPC.")
    return block


#: The headline's proxy point: the exact LQT at the paper's Q1 = 1e8 on the held-out episodes, on ``abs``.
AGEING_HEADLINE = ("heldout", "exact", 1e8)


def pareto_ageing_headline(root: Path) -> str:
    """The headline sentence of the proxy's excess ageing (``abs``)."""
    group, policy, q1 = AGEING_HEADLINE
    rec = read_json(root, "pareto_ageing_abs/pareto_ageing.json")
    e = _ageing_excess(rec, group, policy, q1)
    if e is None or e["excess_ratio"] is None:
        raise BlockError(f"pareto_ageing_abs: no excess of the {policy} at Q1 = {_q1(q1)} on {group}")
    return (f"At equal tracking, the exact LQT tuned by the paper's proxy (`Q1 = {_q1(q1)}`) ages the winding "
            f"insulation {fmt(e['excess_ratio'])} × as much as the ageing-optimal controller on the held-out "
            f"episodes (`abs` model): {fmt(e['life_hours_per_1000h'])} instead of "
            f"{fmt(e['front_life_hours_per_1000h'])} hours of rated life per 1000 h of operation "
            f"(class F, 40 °C, 20 000 h).\n")


def mpc_ageing(root: Path) -> str:
    """The MPC planning with the ageing term against the certified optimum with it, per model, group
    and ``Q_life`` (means over the episodes both ran), from the committed ageing fronts."""
    rows, commands = [], []
    for folder, model in (("pareto_ageing_linear", "linear"), ("pareto_ageing_abs", "abs")):
        rec = read_json(root, f"{folder}/pareto_ageing.json")
        commands.append(f"`{rec['command']}`")
        pts = rec["points"]
        for g in rec["groups"]:
            for q in rec["q_life_grid"].get(g, []):
                opt = [p for p in pts if p["group"] == g and p["series"] == "optimum" and p["value"] == q]
                mpc = [p for p in pts if p["group"] == g and p["series"] == "mpc" and p["value"] == q]
                if not opt or not mpc or mpc[0]["J_ratio"] is None or opt[0]["ageing"] is None:
                    continue  # (the MPC does not run on Fig. 3's 300 000 steps)
                o, m = opt[0], mpc[0]
                rows.append([model, g, f"{q:.0e}".replace("e+0", "e"), fmt(m["J_ratio"]),
                             fmt(m["ageing"] / o["ageing"]) if o["ageing"] else "–",
                             fmt(m["tracking_input"] / o["tracking_input"]), str(m["episodes"])])
    if not rows:
        raise BlockError("no MPC series in the committed ageing fronts")
    return (" and ".join(commands) + "\n\n"
            + table(["model", "group", "Q_life", "MPC J / J*", "MPC ageing ÷ the optimum's",
                     "MPC tracking and input ÷ the optimum's", "episodes solved"], rows))


def bench_ageing_cases(root: Path) -> str:
    """The certified optimum with the ageing term and its budget form per case, from
    docs/results/bench/ageing.json."""
    rec, r = read_bench(root, "ageing")
    rows = []
    for c in r["cases"]:
        if c["error"] is not None:
            rows.append([c["thermal_model"], fmt(c["d0"]), c["problem"], "failed", "–", "–", "–", "–", "–"])
            continue
        mu = "–" if c["life_multiplier"] is None else fmt(c["life_multiplier"])
        groups = str(c["n_groups"]) if c["n_groups"] else "–"
        cuts = str(c["n_cuts"]) if c.get("n_cuts") is not None else "–"
        rows.append([c["thermal_model"], fmt(c["d0"]), c["problem"], fmt(c["cpu_seconds"]), fmt(c["gap"]),
                     str(c["solves"]), groups, cuts, mu])
    ep = r["episode"]
    head = (f"N = {ep['episode_steps']}, `terminal_cost={ep['terminal_cost']}`, `Q1 = {_q1(ep['Q1'])}`, the "
            f"`{ep['reference']}` reference, seed {ep['seed']}"
            + ("; the Fig. 3 rows: N = 300 000, `Q1 = 0`, the paper's constant 1-rad reference, solved on a "
               "truncated horizon ([optimum.md](optimum.md#long-horizons))"
               if any(c["problem"].startswith("Fig. 3") for c in r["cases"]) else "")
            + "; CPU seconds of the solving process.\n\n")
    return _bench_header(rec) + head + table(["model", "d_0 (K)", "problem", "CPU (s)", "gap", "solves", "groups",
                                              "cuts", "μ"], rows)


# ----------------------------------------------------------------------------------- reports

#: The reports over seeds of the shipped algorithms (``ema-degradation report``), in reading order.
SEED_REPORTS = (
    "learned/report_lspi_linear.json", "learned/report_lspi_abs.json",
    "learned/report_res60_linear.json", "learned/report_res60_abs.json",
    "learned/report_residual_lspi_linear.json", "learned/report_residual_lspi_abs.json",
    "learned/report_ars_5seeds.json", "learned/report_ppo_5seeds.json", "learned/report_sac_5seeds.json",
    "learned/report_td3_linear_5seeds.json", "learned/report_td3_abs_5seeds.json",
)


def _agents(root: Path, files: Sequence[str]):
    """(file, thermal model, label, agent entry) of every agent of the reports ``files``."""
    for rel in files:
        rep = read_json(root, rel)
        for model in sorted(rep["by_thermal_model"]):
            for label, entry in rep["by_thermal_model"][model]["agents"].items():
                yield rel, model, label, entry


def _span(values: Sequence[float] | None, digits: str = ".0f") -> str:
    vals = [v for v in (values or []) if v is not None]
    if not vals:
        return "–"
    lo, hi = min(vals), max(vals)
    return f"{lo:{digits}}" if lo == hi else f"{lo:{digits}}–{hi:{digits}}"


def seeds_heldout(root: Path) -> str:
    """Held-out J / J* over seeds of each shipped algorithm (the SEED_REPORTS)."""
    rows = []
    for rel, model, label, e in _agents(root, SEED_REPORTS):
        stat = e.get("heldout", {}).get("J_ratio")
        if stat is None:
            continue
        per_seed = ", ".join(fmt(v) for v in stat["values"])
        rows.append([f"`{label}`", model, str(e["seeds"]), iqm_cell(stat), fmt(stat["best"]), per_seed,
                     f"`{RESULTS / rel}`"])
    return table(["algorithm", "thermal model", "seeds", "held-out J / J*: IQM [95 % CI]", "best", "per seed",
                  "report"], rows, right_from=2)


def seeds_scenarios(root: Path) -> str:
    """IQM of J / J* over seeds on every scenario of the default suite (the SEED_REPORTS)."""
    rows, scenarios = [], ["fig2_q1=1e2", "fig2_q1=1e8", "fig2_q1=1e9", "fig3_q1=1e2", "fig3_q1=1e8", "fig3_q1=1e9"]
    for _rel, model, label, e in _agents(root, SEED_REPORTS):
        if not any(s in e for s in scenarios):
            continue
        rows.append([f"`{label}`", model, *(fmt(e[s]["J_ratio"]["iqm"]) if s in e else "–" for s in scenarios)])
    return table(["algorithm", "thermal model", *scenarios], rows, right_from=2)


def training_cost(root: Path) -> str:
    """Training steps and wall time per run of each shipped algorithm (the SEED_REPORTS)."""
    rows = []
    for rel, model, label, e in _agents(root, SEED_REPORTS):
        rows.append([f"`{label}`", model, str(e["seeds"]), _span(e.get("timesteps"), ",.0f"),
                     _span(e.get("wall_time_s")), f"`{RESULTS / rel}`"])
    return table(["algorithm", "thermal model", "seeds", "steps per run", "wall time per run (s)", "report"],
                 rows, right_from=2)


def analytic_reference(root: Path) -> str:
    """The analytic policies on the suite of the reports (the agents' ±10-rad bound for
    ``causal_preview20``), from the SAC report."""
    rep = read_json(root, "learned/report_sac_5seeds.json")
    rows = []
    for model in sorted(rep["by_thermal_model"]):
        for name, per in rep["by_thermal_model"][model]["analytic"].items():
            rows.append([f"`{name}`", model, *(fmt(per[s]["J_ratio"]) if s in per else "–" for s in
                                               ("heldout", "fig2_q1=1e8", "fig3_q1=1e8"))])
    return table(["policy", "thermal model", "held-out", "fig2_q1=1e8", "fig3_q1=1e8"], rows, right_from=2)


def lspi_q1(root: Path) -> str:
    """The Q1-conditioned LSPI over five seeds at the paper's three Q1 (heldout_q1 and fig2 suites),
    with the causal LQT of the same 60-step window re-designed at each Q1."""
    rows = []
    for model, suffix in (("linear", ""), ("abs", "_abs")):
        for suite in ("heldout_q1", "fig2"):
            rep = read_json(root, f"learned/report_lspi_q1{suffix}_{suite}.json")
            tm = rep["by_thermal_model"][model]
            for label, e in tm["agents"].items():
                scen = [k for k in e if isinstance(e[k], dict) and "J_ratio" in e[k]]
                for s in scen:
                    stat = e[s]["J_ratio"]
                    ref = tm["analytic"].get("causal_preview60", {}).get(s, {}).get("J_ratio")
                    rows.append([f"`{label}`", model, s, str(e["seeds"]), iqm_cell(stat),
                                 ", ".join(fmt(v) for v in stat["values"]), fmt(ref)])
    return table(["agent", "thermal model", "scenario", "seeds", "J / J*: IQM [95 % CI]", "per seed",
                  "causal LQT, 60-step window"], rows, right_from=3)


# ----------------------------------------------------------------------------------- benchmarks

#: What each recorded ratio of a benchmark measures (the keys of its ``ratios``/``goals``).
BENCH_MEASURES = {
    "speedup_vs_numpy": "speed-up over the per-stage numpy recursion",
    "design_seconds": "design time (s)",
    "gain_rel_diff": "largest relative difference of gains and feed-forward",
    "heldout_seconds_max": "slowest held-out optimum (s)",
    "cpu_seconds_max_in_cost": "slowest optimum with the ageing in the cost (CPU s)",
    "cpu_seconds_max_budget": "slowest budget form (CPU s)",
    "cases_failed": "cases that ended in an error",
    "again_wall_s": "the suite's wall time again, the kernels compiled (s)",
    "heldout_peak_GB": "peak memory of the held-out process (GB)",
    "gap_max": "largest relative gap",
    "fig2_seconds_max": "slowest Fig. 2 optimum (s)",
    "fig3_seconds_max": "slowest Fig. 3 optimum (s)",
    "fig3_peak_GB": "peak memory of a Fig. 3 process (GB)",
    "fig3_cpu_seconds_max": "slowest Fig. 3 optimum with the ageing in the cost (CPU s)",
    "fig3_process_peak_GB": "peak memory of the process after the Fig. 3 cases (GB)",
    "step_ms_median": "MPC step, median (ms, wall)",
    "step_ms_p99": "MPC step, 99th percentile (ms, wall)",
    "J_over_optimum_mean": "J / J*, mean over the episodes",
    "J_over_optimum_max": "J / J*, largest",
    "linear_vs_pendulum": "single env, linear, over Pendulum-v1 (steps/s)",
    "abs_vs_pendulum": "single env, abs, over Pendulum-v1 (steps/s)",
    "vector1024_vs_single": "vector env (1024) over the single env",
    "vector64_vs_sync64": "vector env (64) over SyncVectorEnv (64)",
    "output_vs_state_single": "single env, noisy outputs over the full state",
    "output_vs_state_vector1024": "vector env (1024), noisy outputs over the full state",
    "compiled_vs_numpy_batched1024": "compiled step over the numpy step, 1024 rows",
    "compiled_vs_numpy_batched1": "compiled step over the numpy step, 1 row",
    "vector1024_vs_10M_per_s": "vector env (1024) over 10 M steps/s",
    "wall_over_zero_policy": "the suite's wall time over the zero policy's alone",
    "rollouts_over_zero_policy": "the suite's rollouts over the zero policy's",
    "wall_s": "the suite's wall time, a first run (s)",
    "peak_GB": "peak memory, the processes' peaks summed (GB)",
}


def read_bench(root: Path, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The report ``docs/results/bench/NAME.json`` (``ema-degradation bench NAME --json ...``) and its
    benchmark's entry."""
    rec = read_json(root, f"bench/{name}.json")
    if name not in rec:
        raise BlockError(f"{RESULTS / 'bench' / (name + '.json')} holds no {name!r} benchmark")
    return rec, rec[name]


def _bench_header(rec: dict[str, Any]) -> str:
    m = rec.get("machine", {})
    return f"`{rec['command']}` ({m.get('cpus', '?')} CPUs, Python {m.get('python', '?')})\n\n"


def _goals(res: dict[str, Any]) -> str:
    """One row per recorded ratio: what it measures, the value, the goal and whether it is met."""
    lower = set(res.get("lower_is_better", ()))
    rows = []
    for key, value in res.get("ratios", {}).items():
        goal = res.get("goals", {}).get(key)
        if goal is None:
            rows.append([BENCH_MEASURES.get(key, f"`{key}`"), fmt(value), "(reported)", ""])
            continue
        met = value <= goal if key in lower else value >= goal
        rows.append([BENCH_MEASURES.get(key, f"`{key}`"), fmt(value), ("≤ " if key in lower else "≥ ") + fmt(goal),
                     "met" if met else "missed"])
    return table(["measure", "measured", "goal", ""], rows)


def bench_goals(name: str) -> Callable[[Path], str]:
    def block(root: Path) -> str:
        rec, res = read_bench(root, name)
        return _bench_header(rec) + _goals(res)
    block.__doc__ = f"the goals of bench {name} and what it measured, from {RESULTS / 'bench' / (name + '.json')}."
    return block


def bench_lqt(root: Path) -> str:
    """The exact LQT design against the per-stage numpy recursion, from docs/results/bench/lqt.json."""
    rec, r = read_bench(root, "lqt")
    rows = [["horizon N", f"{r['N']:,}"], ["compiled design (s)", fmt(r["exact_design_s"])],
            ["per-stage numpy recursion (s)", fmt(r["numpy_per_stage_s"])],
            ["first call: load or compile the kernels (s)", fmt(r["kernel_load_or_compile_s"])],
            ["relative difference of the gains / feed-forward", f"{fmt(r['gain_rel_diff'])} / "
                                                                 f"{fmt(r['feedforward_rel_diff'])}"],
            ["stored per stage (bytes)", fmt(r["stored_bytes_per_stage"])]]
    return _bench_header(rec) + table(["", "value"], rows) + "\n" + _goals(r)


def bench_optimal_cases(root: Path) -> str:
    """The certified abs optimum per case, from docs/results/bench/optimal.json."""
    rec, r = read_bench(root, "optimal")
    rows = [[c["case"], f"{c['N']:,}", _q1(c["Q1"]), fmt(c["seconds"]), fmt(c["gap"]), str(c["solves"]),
             f"{c['n_groups'] / c['N']:.3f}", fmt(c["process_peak_rss_GB"]), fmt(c["lower_bound"]),
             fmt(c["exact_lqt_over_optimum"]), fmt(c["paper_over_optimum"])] for c in r["cases"]]
    return _bench_header(rec) + table(["case (abs)", "N", "Q1", "time (s)", "gap", "solves", "groups per sample",
                                       "peak RSS (GB)", "J* (lower bound)", "exact LQT / J*", "paper / J*"], rows)


def bench_mpc(root: Path) -> str:
    """The MPC's default (Riccati active-set) solver against its OSQP path on the same episodes, from
    docs/results/bench/mpc.json."""
    rec, r = read_bench(root, "mpc")
    b, t = r["baseline_osqp"], r["ratios"]
    share = r["osqp_fallback_steps"] / r["steps"] if r["steps"] else 0.0
    rows = [["step, median (ms, wall)", fmt(t["step_ms_median"]), fmt(b["step_ms_median"])],
            ["step, 99th percentile (ms, wall)", fmt(t["step_ms_p99"]), fmt(b["step_ms_p99"])],
            ["step, median / 99th percentile (ms, CPU)", f"{fmt(r['cpu_step_ms_median'])} / "
                                                         f"{fmt(r['cpu_step_ms_p99'])}", "–"],
            ["J / J*, mean", fmt(t["J_over_optimum_mean"]), fmt(b["J_over_optimum_mean"])],
            ["J / J*, largest", fmt(t["J_over_optimum_max"]), fmt(b["J_over_optimum_max"])],
            ["steps solved by OSQP", f"{r['osqp_fallback_steps']:,} of {r['steps']:,} ({100 * share:.1f} %)",
             f"{r['steps']:,}"]]
    rows += [["median step of the OSQP path over the default's", "", fmt(b["speedup_median"])],
             ["J of the default over the OSQP path's, mean", fmt(b["J_ratio_to_osqp_mean"]), ""]]
    return (_bench_header(rec) + f"Horizon {r['horizon']}, {len(r['J_over_optimum'])} held-out episodes.\n\n"
            + table(["", "default (`solver=\"riccati\"`)", "`solver=\"osqp\"`"], rows))


def bench_mpc_horizon(root: Path) -> str:
    """The MPC's horizon study, from docs/results/bench/mpc.json."""
    rec, r = read_bench(root, "mpc")
    rows = [[str(h["H"]), fmt(h["J_over_optimum_mean"]), fmt(h["J_over_optimum_max"]), fmt(h["step_ms_median"]),
             fmt(h["step_ms_p99"])] for h in r["horizon_study"]]
    return _bench_header(rec) + table(["H", "J / J* mean", "J / J* max", "step median (ms)", "step p99 (ms)"],
                                      rows, right_from=0)


def bench_env(root: Path) -> str:
    """The env's step throughput against its baselines, from docs/results/bench/env.json."""
    rec, r = read_bench(root, "env")
    rates = [[f"`{k.removesuffix('_per_s')}`", f"{v:,.0f}"] for k, v in r.items() if k.endswith("_per_s")]
    return _bench_header(rec) + table(["run", "steps per second"], rates) + "\n" + _goals(r)


def bench_compare(root: Path) -> str:
    """The main job's wall time by phase and by policy family, against the zero policy alone,
    from docs/results/bench/compare.json."""
    rec, r = read_bench(root, "compare")
    wall = r["wall_s"]
    rows = [[f"phase: {name}", f"{sec:.2f}", f"{sec / wall:.0%}"] for name, sec in r["phases_s"].items()]
    rows += [[f"rollouts of the {name}", f"{sec:.2f}", f"{sec / wall:.0%}"]
             for name, sec in r["rollouts_by_family_s"].items()]
    if "again" in r:
        rows.append(["again, the kernels compiled (wall)", f"{r['again']['wall_s']:.2f}", ""])
    rows.append(["the same scenarios, zero policy alone", f"{r['zero_policy']['wall_s']:.2f}", ""])
    peak = r["peak_rss_MB"]
    first = "on a first run (empty caches, every kernel compiled)" if "again" in r else "in all"
    head = (f"suite `{r['suite']}`, {r['workers']} worker(s): {wall:.1f} s {first}; peak memory "
            f"{peak['self']:.0f} MB (the command), {peak['children']:.0f} MB (its largest worker)\n\n")
    return _bench_header(rec) + head + table(["part", "seconds", "share"], rows) + "\n" + _goals(r)


# ----------------------------------------------------------------------------------- shipped agents

PRETRAINED = Path("train/pretrained")


def _read_agent(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """An agent folder's ``config.yml`` and ``best.json``."""
    import yaml  # a dependency of the project; only this block reads YAML

    rel = folder.relative_to(folder.parent.parent.parent)
    try:
        config = yaml.safe_load((folder / "config.yml").read_text(encoding="utf-8"))
        best = json.loads((folder / "best.json").read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise BlockError(f"{rel}: missing {Path(exc.filename).name}") from None
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise BlockError(f"{rel}: unreadable: {exc}") from None
    return config, best


def pretrained_agents(root: Path) -> str:
    """The shipped agents: training env, seed, the step and validation cost at which the model
    was kept, and the command, from train/pretrained/*/config.yml and best.json."""
    folders = sorted(p for p in (root / PRETRAINED).iterdir() if (p / "config.yml").is_file())
    if not folders:
        raise BlockError(f"no agent folders in {PRETRAINED}")
    rows = []
    for folder in folders:
        cfg, best = _read_agent(folder)
        env, hp = cfg.get("env_kwargs") or {}, cfg.get("hyperparams") or {}
        extra = [f"{k}: {hp[k]}" for k in ("base", "base_preview_steps", "frame_stack") if k in hp]
        algo = cfg["algo"] + (f" ({', '.join(extra)})" if extra else "")
        rows.append([f"`{folder.name}`", algo, env.get("thermal_model", "linear"), env.get("observation", "state"),
                     str(env.get("preview_steps", 0)), str(cfg["seed"]),
                     f"{best['timesteps']:,}", f"{cfg['n_timesteps']:,}", f"{best['J_mean']:,.0f}",
                     f"`{cfg.get('name', '')}`", f"`{' '.join(str(cfg['command']).split())}`"])
    header = ["folder", "algo", "thermal model", "observation", "preview", "seed", "kept at step", "steps asked",
              "validation J", "run", "command"]
    lines = table(header, rows, right_from=4).splitlines()
    lines[1] = "| " + " | ".join("---:" if 4 <= i < 9 else "---" for i in range(len(header))) + " |"
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------- the blocks

BLOCKS: dict[str, Callable[[Path], str]] = {
    "compare-linear-j": compare_ratio("compare_linear"),
    "compare-linear-rmse": compare_rmse("compare_linear"),
    "compare-abs-j": compare_ratio("compare_abs"),
    "compare-abs-j-exact": compare_ratio("compare_abs", "J_ratio_exact"),
    "compare-abs-rmse": compare_rmse("compare_abs"),
    "compare-output-j": compare_ratio("compare_output"),
    "compare-output-rmse": compare_rmse("compare_output"),
    "compare-commands": compare_commands,
    "fig3-claims": fig3_claims,
    "pareto-linear": pareto_ratio("pareto_linear"),
    "pareto-abs": pareto_ratio("pareto_abs"),
    "pareto-ageing-linear": pareto_ageing("pareto_ageing_linear"),
    "pareto-ageing-abs": pareto_ageing("pareto_ageing_abs"),
    "pareto-ageing-headline": pareto_ageing_headline,
    "pareto-ageing-abs-facts": pareto_ageing_facts("pareto_ageing_abs"),
    "pareto-ageing-linear-facts": pareto_ageing_facts("pareto_ageing_linear"),
    "seeds-heldout": seeds_heldout,
    "seeds-scenarios": seeds_scenarios,
    "training-cost": training_cost,
    "analytic-reference": analytic_reference,
    "lspi-q1": lspi_q1,
    "pretrained-agents": pretrained_agents,
    "bench-lqt": bench_lqt,
    "bench-optimal-cases": bench_optimal_cases,
    "bench-optimal-goals": bench_goals("optimal"),
    "bench-ageing": bench_ageing_cases,
    "bench-ageing-goals": bench_goals("ageing"),
    "mpc-ageing": mpc_ageing,
    "bench-mpc": bench_mpc,
    "bench-mpc-goals": bench_goals("mpc"),
    "bench-mpc-horizon": bench_mpc_horizon,
    # docs/results/bench/env.json is not committed yet: add a block ``bench-env`` to
    # performance.md once it is (``ema-degradation bench env --json docs/results/bench/env.json``)
    "bench-env": bench_env,
    "bench-compare": bench_compare,
}


def pages(root: Path) -> list[Path]:
    """README.md, docs/*.md and train/pretrained/README.md under ``root`` (those that exist)."""
    out = [root / "README.md"] if (root / "README.md").is_file() else []
    out += sorted((root / "docs").glob("*.md"))
    return out + ([root / PRETRAINED / "README.md"] if (root / PRETRAINED / "README.md").is_file() else [])


def render(root: Path, text: str) -> tuple[str, list[tuple[str, str]]]:
    """``text`` with every generated block rewritten, and the (name, reason) of blocks that failed."""
    failures: list[tuple[str, str]] = []

    def sub(m: re.Match[str]) -> str:
        name = m.group("name")
        try:
            if name not in BLOCKS:
                raise BlockError(f"no generator named {name!r} (known: {', '.join(BLOCKS)})")
            body = BLOCKS[name](root)
        except BlockError as exc:
            failures.append((name, str(exc)))
            return m.group(0)
        except (KeyError, TypeError, ValueError) as exc:
            failures.append((name, f"a results file lacks what the table reads: {exc!r}"))
            return m.group(0)
        return m.group(1) + body + m.group(4)

    return MARKER.sub(sub, text), failures


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or ``--check``) the generated blocks; returns the exit status."""
    ap = argparse.ArgumentParser(prog="docs/build.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 naming each stale block")
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent,
                    help="the project folder (default: the one holding this script)")
    args = ap.parse_args(argv)
    root = args.root.resolve()
    stale: list[str] = []
    broken: list[str] = []
    for page in pages(root):
        old = page.read_text(encoding="utf-8")
        new, failures = render(root, old)
        rel = page.relative_to(root).as_posix()
        broken += [f"{rel}: block {name}: {reason}" for name, reason in failures]
        if new == old:
            continue
        if args.check:
            old_blocks = {m.group("name"): m.group("body") for m in MARKER.finditer(old)}
            new_blocks = {m.group("name"): m.group("body") for m in MARKER.finditer(new)}
            stale += [f"{rel}: block {n} differs from the committed outputs ({(BLOCKS[n].__doc__ or '').strip()})"
                      for n in new_blocks if new_blocks[n] != old_blocks.get(n)]
        else:
            page.write_text(new, encoding="utf-8")
            print(f"rewrote {rel}")
    for line in broken + stale:
        print(f"docs/build.py: {line}", file=sys.stderr)
    return 1 if broken or stale else 0


if __name__ == "__main__":
    sys.exit(main())
