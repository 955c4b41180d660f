"""``ema-degradation optima``: the shipped table of certified optima ``J*`` of the fixed suites.

The scenarios of ``compare`` (its ``default`` suite, hence ``--quick``), ``pareto`` (the 20
held-out episodes at every ``Q1`` of its default grid, hence ``--quick``) and ``pareto --objective
ageing`` (``pareto_ageing``: its groups at every ``Q_life`` of their default grids) are fixed and seeded;
their certified optima, on both thermal models, ship with the package
(``train/evaluation/optima/<suite>_<thermal model>.json``: lower and upper bound, gap, the optimal
plan's metrics and the versions of the solver, keyed by a digest of everything that defines the
problem: :func:`train.evaluation.optimum.cache_key`). ``compare``, ``evaluate``, ``pareto`` and
``report`` look an optimum up there first, then in the disk cache (``--no-cache`` skips the
disk cache only), and solve only what neither holds.

- ``optima build``: (re)write the table of the suites and thermal models named: every optimum is
  taken from the tables already written, else from the disk cache (``$EMA_DEGRADATION_CACHE``,
  default ``~/.cache/ema-degradation``), else solved (and cached). Only certified optima are
  written (lower bound ≤ upper bound, gap within the tolerance); the file is rewritten after
  each new entry, so an interrupted build keeps what it had and resumes from it.
- ``optima check``: re-solve a sample of the table's entries and compare: both certified, the
  two certified intervals ``[LB, UB]`` overlap (each contains the true optimum) and the lower
  bounds agree to the gap tolerance. Exit status 1 if an entry does not.
"""

from __future__ import annotations

import argparse
import math
import random
import time
from pathlib import Path
from typing import Any

from ..errors import UsageError
from ..evaluation.optimum import (
    DEFAULT_GAP,
    SHIPPED_DIR,
    SHIPPED_SUITES,
    SHIPPED_THERMAL_MODELS,
    _read_table,
    build_table,
    certified_optimum,
    default_cache_dir,
    is_certified,
    shipped_problems,
    table_path,
)
from ..io import check_output_dir
from .options import positive_int

__all__ = ["register", "run_build", "run_check", "check_entries"]


def _sample(text: str) -> int | None:
    """``--sample``: ``all`` (None) or a positive integer (:func:`~train.cli.options.positive_int`)."""
    if text == "all":
        return None
    try:
        return positive_int(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'all', got {text!r}") from None


def register(sub: Any) -> None:
    p = sub.add_parser("optima", help="the shipped table of certified optima J* of the fixed suites: build, check",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cmds = p.add_subparsers(dest="optima_command", metavar="ACTION", parser_class=type(p))
    cmds.required = True
    for name, help_text in (("build", "(re)write the table from the tables, the disk cache, or by solving"),
                            ("check", "re-solve a sample of the table's entries and compare them")):
        q = cmds.add_parser(name, help=help_text, description=help_text)
        q.add_argument("--suite", choices=[*SHIPPED_SUITES, "all"], default="all",
                       help="compare (its default suite, --quick included), pareto (held-out × Q1 grid), "
                            "pareto_ageing (Fig. 3 and held-out × Q_life grids) or all (default: %(default)s)")
        q.add_argument("--thermal-model", choices=[*SHIPPED_THERMAL_MODELS, "all"], default="all",
                       help="default: %(default)s")
        q.add_argument("--dir", metavar="DIR", default=None,
                       help=f"folder of the tables (default: the package's, {SHIPPED_DIR})")
        if name == "build":
            q.add_argument("--no-cache", action="store_true",
                           help="do not read or write the disk cache: solve what the tables do not hold")
            q.set_defaults(func=run_build)
        else:
            q.add_argument("--sample", type=_sample, default=5, metavar="K",
                           help="re-solve K entries drawn at random (an integer >= 1, or all; default 5)")
            q.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                           help="draw only entries of episodes of at most N steps (e.g. 3000: the held-out ones)")
            q.add_argument("--seed", type=int, default=0, help="seed of the draw (default %(default)s)")
            q.set_defaults(func=run_check)


def _selection(args: argparse.Namespace) -> list[tuple[str, str]]:
    suites = SHIPPED_SUITES if args.suite == "all" else (args.suite,)
    models = SHIPPED_THERMAL_MODELS if args.thermal_model == "all" else (args.thermal_model,)
    return [(s, m) for s in suites for m in models]


def run_build(args: argparse.Namespace) -> int:
    folder = SHIPPED_DIR if args.dir is None else check_output_dir(args.dir, "--dir")
    cache = None if args.no_cache else default_cache_dir()
    t0 = time.perf_counter()
    missing = []
    for suite, model in _selection(args):
        res = build_table(suite, model, folder=folder, cache_dir=cache, log=lambda m: print(m, flush=True))
        print(f"wrote {res['path']}: {res['entries']} optima ({res['reused']} from the tables, {res['cached']} from "
              f"the cache, {res['solved']} solved)", flush=True)
        missing += [f"{suite} {model} {m['scenario']}: {m['reason']}" for m in res["missing"]]
    for line in missing:
        print(f"not certified, not written: {line}")
    print(f"optima build: {time.perf_counter() - t0:.1f} s")
    return 1 if missing else 0


def check_entries(pairs: list[tuple[str, str]], folder: Any = None, sample: int | None = 5,
                  max_steps: int | None = None, seed: int = 0, log: Any = print) -> list[dict[str, Any]]:
    """Re-solve ``sample`` entries (None: all) of the tables of ``pairs`` (suite, thermal model),
    drawn with ``seed`` among the episodes of at most ``max_steps`` steps, and compare each with its
    table entry. Returns one dict per entry re-solved (``ok``, ``why``, both bounds); a
    problem of the suites that has no entry, or an entry that is no problem of the suites any
    more (stale: its definition changed), is returned with ``ok`` False and not solved.

    Raises:
        UsageError: a table that does not exist.
    """
    candidates, out = [], []
    for suite, model in pairs:
        path = table_path(suite, model, folder)
        if not path.is_file():
            raise UsageError(f"--suite {suite} --thermal-model {model}: no table {path} (write it with optima build)")
        table = _read_table(path)
        problems = {p.key: p for p in shipped_problems(suite, model)}
        for key in sorted(set(table) - set(problems)):
            out.append({"suite": suite, "thermal_model": model, "scenario": table[key].get("scenario"), "ok": False,
                        "why": "stale: no problem of the suite has this key"})
        for key in sorted(set(problems) - set(table)):
            out.append({"suite": suite, "thermal_model": model, "scenario": problems[key].scenario, "ok": False,
                        "why": "missing from the table"})
        candidates += [(suite, model, problems[k], table[k]) for k in sorted(set(table) & set(problems))
                       if max_steps is None or problems[k].config.episode_steps <= max_steps]
    chosen = candidates if sample is None or sample >= len(candidates) else random.Random(seed).sample(candidates, sample)
    for suite, model, prob, entry in chosen:
        opt = certified_optimum(prob.config, prob.reference, prob.z0, DEFAULT_GAP)
        row = {"suite": suite, "thermal_model": model, "scenario": prob.scenario, "steps": prob.config.episode_steps,
               "table": [entry["lower_bound"], entry["upper_bound"]], "solved": [opt.J_star, opt.upper_bound],
               "seconds": opt.seconds, **compare_optimum(entry, opt)}
        log(f"{suite} {model} {prob.scenario}: {'ok' if row['ok'] else 'MISMATCH'} (table LB {entry['lower_bound']:.10g}"
            f" UB {entry['upper_bound']:.10g}; solved LB {opt.J_star if opt.J_star is not None else float('nan'):.10g}"
            f" UB {opt.upper_bound if opt.upper_bound is not None else float('nan'):.10g}; {opt.seconds:.1f} s)"
            + (f": {row['why']}" if row["why"] else ""))
        out.append(row)
    return out


def compare_optimum(entry: dict[str, Any], opt: Any, gap_tol: float = DEFAULT_GAP) -> dict[str, Any]:
    """``{"ok", "why"}``: whether a fresh optimum ``opt`` agrees with a table ``entry``: both
    certified, their intervals ``[LB, UB]`` overlap (each holds the true optimum), and the lower
    bounds agree within ``gap_tol``."""
    if opt.reason or not is_certified(opt.J_star, opt.upper_bound, opt.gap, gap_tol):
        return {"ok": False, "why": f"the new solve is not certified ({opt.reason or 'bounds'})"}
    lb0, ub0 = float(entry["lower_bound"]), float(entry["upper_bound"])
    tiny = 1e-9 * max(1.0, ub0)
    if max(lb0, opt.J_star) > min(ub0, opt.upper_bound) + tiny:
        return {"ok": False, "why": "the certified intervals do not overlap"}
    if not math.isclose(lb0, opt.J_star, rel_tol=gap_tol, abs_tol=1e-12):
        return {"ok": False, "why": f"the lower bounds differ by more than {gap_tol:g}"}
    return {"ok": True, "why": ""}


def run_check(args: argparse.Namespace) -> int:
    folder = SHIPPED_DIR if args.dir is None else Path(args.dir)
    for suite, model in _selection(args):
        if not table_path(suite, model, folder).is_file():
            flag = "--dir" if args.dir is not None else "--suite/--thermal-model"
            raise UsageError(f"{flag}: no table {table_path(suite, model, folder)} of suite {suite} on the {model} "
                             "thermal model (write it with ema-degradation optima build)")
    rows = check_entries(_selection(args), folder, args.sample, args.max_steps, args.seed,
                         log=lambda m: print(m, flush=True))
    bad = [r for r in rows if not r["ok"]]
    for r in bad:
        if "table" not in r:
            print(f"{r['suite']} {r['thermal_model']} {r['scenario']}: {r['why']}")
    solved = [r for r in rows if "table" in r]
    print(f"optima check: {len(solved)} re-solved, {sum(r['ok'] for r in solved)} agree; "
          f"{len(bad)} problem(s)")
    return 1 if bad else 0
