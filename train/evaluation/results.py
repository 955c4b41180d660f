"""Results of an evaluation: the files (CSV, JSON) and the tables on the terminal.

Files (each written atomically): ``results.csv`` (one row per policy and scenario, every metric),
``summary.csv`` (means per policy and group, :func:`train.evaluation.metrics.summarise`) and
``results.json`` (rows, summary, the command and the configuration).

Tables (:func:`print_tables`): by default two tables a person reads at a glance, one row per policy
and one column per scenario group — ``J / J_exact``, then tracking RMSE and peak winding
temperature — and with ``per_scenario`` the full table of every metric per scenario.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from ..io import atomic_write_text, write_json
from .metrics import SUMMARY_METRICS, summarise, undefined_ratio
from .protocol import FULL_INFORMATION

__all__ = ["write_results", "print_tables", "fmt"]


def fmt(v: Any) -> str:
    """A number for a table: 4 significant digits, scientific outside [1e-3, 1e6); ``-`` for None,
    ``undefined`` for inf or NaN (never printed as a result)."""
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "undefined"
        if v == 0:
            return "0"
        a = abs(v)
        return f"{v:.4g}" if 1e-3 <= a < 1e6 else f"{v:.3e}"
    return str(v)


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if v is None else repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def write_results(out_dir: str | Path, result: dict[str, Any], record: dict[str, Any]) -> list[Path]:
    """``results.csv``, ``summary.csv`` and ``results.json`` in ``out_dir`` (module docstring)."""
    out = Path(out_dir)
    rows = result["rows"]
    summary = summarise(rows)
    atomic_write_text(out / "results.csv", _csv(rows))
    atomic_write_text(out / "summary.csv", _csv(summary))
    write_json(out / "results.json", {**record, "summary": summary, "rows": rows})
    return [out / "results.csv", out / "summary.csv", out / "results.json"]


def _wide(summary: list[dict[str, Any]], title: str, cell) -> Table:
    policies = list(dict.fromkeys(s["policy"] for s in summary))
    groups = list(dict.fromkeys(s["scenario"] for s in summary))
    by = {(s["policy"], s["scenario"]): s for s in summary}
    table = Table(title=title)
    table.add_column("policy")
    for g in groups:
        table.add_column(g, justify="right")
    for p in policies:
        table.add_row(p, *(cell(by[p, g]) if (p, g) in by else "" for g in groups))
    return table


def _cell_na(s: dict[str, Any], text: str) -> str:
    return "n/a" if s["episodes"] == 0 else text


def print_tables(summary: list[dict[str, Any]], rows: list[dict[str, Any]] | None = None, title: str = "evaluation",
                 per_scenario: bool = False, file: Any = None) -> None:
    """The summary as the two at-a-glance tables (module docstring), the full per-scenario table
    of ``rows`` if ``per_scenario``, why a row's ``J / J*`` is undefined (``J* = 0``), and the
    reasons of any policy not available for a scenario."""
    console = Console(file=file, width=220)
    gaps = [s["J_star_gap"] for s in summary if s.get("J_star_gap") is not None]
    star = ("J* = the certified optimum of the simulated model" + (f", gap ≤ {max(gaps):.2g}" if gaps and max(gaps) > 0
                                                                    else "")) if gaps else "J* not computed"
    if gaps and any(s["policy"] == FULL_INFORMATION for s in summary):
        star = "J* = the optimum with full information: the exact LQT that sees the state, same episode and noise"
    console.print(_wide(summary, f"{title}: J / J* ({star}; held-out: mean over its episodes)",
                        lambda s: _cell_na(s, fmt(s["J_ratio"]))))
    if any(s.get("J_ratio_exact") is not None and s.get("J_ratio") is not None
           and abs(s["J_ratio_exact"] - s["J_ratio"]) > 1e-12 * abs(s["J_ratio"]) for s in summary):
        console.print(_wide(summary, "J / J_exact (the exact finite-horizon LQT, designed on the linear model, = 1)",
                            lambda s: _cell_na(s, fmt(s["J_ratio_exact"]))))
    console.print(_wide(summary, "tracking RMSE (rad) / peak winding temperature above ambient (K)",
                        lambda s: _cell_na(s, f"{fmt(s['rmse'])} / {fmt(s['peak_temperature'])}")))
    if per_scenario and rows is not None:
        cols: Sequence[str] = ["policy", "scenario", *SUMMARY_METRICS]
        table = Table(title=f"{title}: every scenario")
        for c in cols:
            table.add_column(c, justify="left" if c in ("policy", "scenario") else "right")
        for r in rows:
            table.add_row(*(fmt(r.get(c)) for c in cols))
        console.print(table)
    for r in rows or ():
        why = undefined_ratio(r.get("J"), r.get("J_star")) if r.get("available", True) else ""
        if why:
            console.print(f"[yellow]J / J* undefined[/yellow]: {r['policy']} on {r['scenario']}: {why}",
                          markup=True, highlight=False)
    missing = [s for s in summary if s["unavailable"]]
    for s in missing:
        console.print(f"[yellow]not available[/yellow]: {s['policy']} on {s['scenario']}: {s['unavailable']}",
                      markup=True, highlight=False)
