"""RL results across seeds, next to the analytic controllers (the tables of ``docs/results.md``).

    ema-degradation report RUN_DIR [RUN_DIR ...] --out results/rl [--suite default]

Every run folder (``ema-degradation train`` output, or a ``train/pretrained/<name>/`` folder) is
evaluated on the suite (:mod:`train.evaluation`) with the thermal model it was trained on, next to
the analytic policies on the same episodes. Per algorithm (residual agents: per algorithm and
base controller, ``residual_lspi[base=causal]``) and thermal model it reports, over the seeds:
the mean, standard deviation, interquartile mean (IQM) and a 95 % bootstrap confidence interval
of the IQM (``scipy.stats.bootstrap``, percentile method, 2000 resamples, seed 0) of each agent's
``J / J*`` (``J*`` the optimum of the simulated model: the exact LQT on the linear model, the
certified optimum on ``abs``; mean over the held-out episodes, and per paper scenario), its tracking
RMSE and peak temperature (held-out means), and the training steps and wall time from the run's
``metrics.json``. Beside the analytic policies: the causal LQT with each agent's preview window
and action bound (``causal_preview<H>``, the same information and authority; with agents of one
window and different bounds, ``causal_preview<H>_limit<L>``), its ``J / J*`` to the same ``J*``,
and, for residual agents, their base controller (``base_<base>_preview<H>``, ``H`` the base's window,
the agent's unless ``base_preview_steps`` says otherwise: a run's agent with its residual zeroed,
which acts as its base bit for bit). The certified optima are solved in the same on-disk cache
as ``compare``'s (:func:`train.evaluation.optimum.default_cache_dir`). Writes ``report.json`` and
``report.md`` atomically.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from ema_env.config import DEFAULT_ACTION_LIMIT

from .evaluation.metrics import ratio, summarise
from .evaluation.optimum import OptimumPool, default_cache_dir
from .evaluation.policies import make_policies
from .evaluation.protocol import check_inputs, evaluate, scenario_configs
from .evaluation.scenarios import select_scenarios
from .provenance import portable_path
from .rl.agents import agent_thermal_model, load_agent, read_agent_config

__all__ = ["ANALYTIC_IN_REPORT", "iqm", "iqm_ci", "run_info", "report", "to_markdown"]

ANALYTIC_IN_REPORT = ("exact", "paper", "causal", "classical")


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``)."""
    from scipy.stats import trim_mean  # (scipy.stats takes a second to import)

    return float(trim_mean(np.asarray(x, dtype=np.float64), 0.25))


def iqm_ci(x: np.ndarray, confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the IQM (NaNs if fewer than 2 values)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size < 2 or np.all(x == x[0]):
        return (float(x[0]), float(x[0])) if x.size else (float("nan"), float("nan"))
    from scipy.stats import bootstrap

    res = bootstrap((x,), iqm, confidence_level=confidence, n_resamples=2000, method="percentile",
                    random_state=np.random.default_rng(seed), vectorized=False)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def run_info(folder: Path) -> dict[str, Any]:
    """What the report needs of a run or agent folder: algorithm, seed, thermal model, training
    steps and wall time (from its ``metrics.json`` or its run's), env kwargs."""
    from .rl.algorithms import RESIDUAL
    from .rl.residual import ResidualSettings
    from .rl.trainer import read_metrics  # (imports Stable-Baselines3)

    cfg = read_agent_config(folder)
    metrics = read_metrics(folder) or read_metrics(folder.parent) or {}
    env_kwargs = dict(cfg.get("env_kwargs") or {})
    settings = ResidualSettings.from_hyperparams(cfg.get("hyperparams") or {}) if cfg["algo"] in RESIDUAL else None
    base = settings.base if settings else None
    base_preview = None if settings is None else settings.base_preview_steps
    window = "" if base_preview is None else f",base_preview={base_preview}"
    label = cfg["algo"] if base is None else f"{cfg['algo']}[base={base}{window}]"
    return {
        "algo": cfg["algo"],
        "base": base,  # a residual agent's base controller, else None
        "base_preview_steps": base_preview,  # its window when not the agent's, else None
        "label": label,  # the rows of the report
        "seed": cfg.get("seed"),
        "thermal_model": agent_thermal_model(folder),
        "timesteps": metrics.get("timesteps"),
        "wall_time_s": metrics.get("wall_time_s"),
        "env_kwargs": env_kwargs,
    }


def report(runs: list[Path], suite_name: str = "default", horizon: int | None = None,
           progress: bool = True, optimum_pool: OptimumPool | None = None) -> dict[str, Any]:
    """Evaluate the runs and the analytic policies; aggregate per (algo, thermal model).
    ``optimum_pool``: where the certified optima are solved (default: one worker with the cache of
    :func:`train.evaluation.optimum.default_cache_dir`, as ``compare``)."""
    with contextlib.ExitStack() as stack:
        pool = optimum_pool or stack.enter_context(OptimumPool(workers=1, cache_dir=default_cache_dir()))
        return _report(runs, suite_name, horizon, progress, pool)


def _report(runs: list[Path], suite_name: str, horizon: int | None, progress: bool,
            pool: OptimumPool) -> dict[str, Any]:
    infos = {str(r): run_info(r) for r in runs}
    scen = select_scenarios(suite_name, None, horizon)
    out: dict[str, Any] = {"suite": suite_name, "runs": {portable_path(k): v for k, v in infos.items()},
                           "by_thermal_model": {}}
    for tm in sorted({i["thermal_model"] for i in infos.values()}):
        mine = [r for r in runs if infos[str(r)]["thermal_model"] == tm]
        pols = make_policies(list(ANALYTIC_IN_REPORT), [load_agent(r) for r in mine])
        # agents by the run name their config.yml records (a run's best/ folder has its run's), else
        # by their folder (load_agent's name): the seeds' identifiers, so that they stay apart
        names = {}
        for p, r in zip(pols[len(ANALYTIC_IN_REPORT):], mine):
            p.name = names[str(r)] = f"{infos[str(r)]['algo']}:{p.spec.run_name or p.name}"
        on_tm = {"thermal_model": tm}
        scen_configs = scenario_configs(scen, on_tm)  # the suite on this thermal model, built once
        res = evaluate(scen, pols, progress=progress, optimum_pool=pool,
                       configs=check_inputs(scen, pols, on_tm, scen_configs))
        rows = list(res["rows"])
        # the causal LQT with each agent's interface (preview window and action bound): the same
        # information and authority as that agent; J / J* with the J* of the scenario as above
        windows = sorted({(int(infos[str(r)]["env_kwargs"]["preview_steps"]),
                           float(infos[str(r)]["env_kwargs"].get("action_limit", DEFAULT_ACTION_LIMIT)))
                          for r in mine if infos[str(r)]["env_kwargs"].get("preview_steps")})
        star_of = {row["scenario"]: {k: row[k] for k in ("J_star", "J_star_gap", "J_star_source")}
                   for row in rows}
        j_exact = {row["scenario"]: row["J"] for row in rows if row["policy"] == "exact"}
        previews = []
        for H, limit in windows:
            name = f"causal_preview{H}" if sum(h == H for h, _ in windows) == 1 else f"causal_preview{H}_limit{limit:g}"
            overrides = {"thermal_model": tm, "preview_steps": H, "action_limit": limit}
            extra = evaluate(scen, make_policies(["causal"]), env_overrides=overrides, progress=progress,
                             optimum=False)["rows"]
            for row in extra:
                star = star_of[row["scenario"]]
                rows.append({**row, **star, "policy": name, "J_ratio": ratio(row["J"], star["J_star"]),
                             "J_ratio_exact": ratio(row["J"], j_exact[row["scenario"]])})
            previews.append(name)
        # a residual agent's base controller: the agent with its residual zeroed (bit for bit the
        # base's episodes), once per (base, interface) among the runs
        from .evaluation.policies import AGENT_INTERFACE_KEYS
        from .rl.residual import base_window, zero_residual

        bases: dict[str, Path] = {}
        seen: dict[tuple, str] = {}
        for r in mine:
            base = infos[str(r)]["base"]
            if base is None:  # not a residual agent
                continue
            env = infos[str(r)]["env_kwargs"]
            H_base = base_window(infos[str(r)]["base_preview_steps"], int(env.get("preview_steps", 0)))
            key = (base, H_base, *(repr(env.get(k)) for k in AGENT_INTERFACE_KEYS))
            if key not in seen:
                name = f"base_{base}_preview{H_base}"
                seen[key] = name if name not in bases else f"{name}_{len(bases)}"
                bases[seen[key]] = r
        for name, r in bases.items():
            entry = make_policies([], [load_agent(r)])[0]
            zero_residual(entry.spec.model)
            entry.name = name
            rows += evaluate(scen, [entry], progress=progress, optimum_pool=pool,
                             configs=check_inputs(scen, [entry], on_tm, scen_configs))["rows"]
        summ = summarise(rows)
        per_policy: dict[str, dict[str, Any]] = {}
        for s in summ:
            per_policy.setdefault(s["policy"], {})[s["scenario"]] = s
        algos: dict[str, Any] = {}
        for r in mine:
            algos.setdefault(infos[str(r)]["label"], []).append((r, per_policy[names[str(r)]]))
        agg: dict[str, Any] = {}
        for algo, items in algos.items():
            entry: dict[str, Any] = {"seeds": len(items), "runs": [portable_path(r) for r, _ in items]}
            for scenario in items[0][1]:
                for metric in ("J_ratio", "rmse", "peak_temperature"):
                    vals = np.array([d[scenario][metric] for _, d in items], dtype=np.float64)
                    lo, hi = iqm_ci(vals)
                    entry.setdefault(scenario, {})[metric] = {
                        "values": vals.tolist(), "mean": float(vals.mean()), "std": float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
                        "iqm": iqm(vals), "iqm_ci95": [lo, hi], "best": float(vals.min()) if metric != "peak_temperature" else None,
                    }
            entry["timesteps"] = [infos[str(r)]["timesteps"] for r, _ in items]
            entry["wall_time_s"] = [infos[str(r)]["wall_time_s"] for r, _ in items]
            agg[algo] = entry
        analytic = {p: per_policy[p] for p in (*ANALYTIC_IN_REPORT, *previews, *bases)}
        out["by_thermal_model"][tm] = {"agents": agg, "analytic": analytic}
    return out


def to_markdown(rep: dict[str, Any]) -> str:
    lines = []
    for tm, block in rep["by_thermal_model"].items():
        lines.append(f"### thermal_model = {tm!r}\n")
        scen_names = list(next(iter(block["analytic"].values())).keys())
        head = "| policy | seeds | " + " | ".join(f"J/J* {s}" for s in scen_names) + " | RMSE held-out (rad) | peak T held-out (K) | steps | wall (s) |"
        lines.append(head)
        lines.append("|" + "---|" * (head.count("|") - 1))
        for name, d in block["analytic"].items():
            cells = [f"{d[s]['J_ratio']:.4g}" for s in scen_names]
            held = d.get("heldout")
            tail = f"{held['rmse']:.4g} | {held['peak_temperature']:.4g}" if held else "– | –"
            lines.append(f"| {name} | – | " + " | ".join(cells) + f" | {tail} | – | – |")
        for algo, e in block["agents"].items():
            cells = []
            for s in scen_names:
                m = e[s]["J_ratio"]
                cells.append(f"{m['iqm']:.4g} [{m['iqm_ci95'][0]:.4g}, {m['iqm_ci95'][1]:.4g}] (best {m['best']:.4g})")
            held = e.get("heldout")
            tail = f"{held['rmse']['iqm']:.4g} | {held['peak_temperature']['iqm']:.4g}" if held else "– | –"
            steps = "/".join(str(t) for t in e["timesteps"])
            wall = "/".join(f"{w:.0f}" if w else "?" for w in e["wall_time_s"])
            lines.append(f"| {algo} (IQM [95 % CI]) | {e['seeds']} | " + " | ".join(cells) +
                         f" | {tail} | {steps} | {wall} |")
        lines.append("")
    return "\n".join(lines)
