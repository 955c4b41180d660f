"""``ema-degradation reproduce --figure 2|3``: the paper's Fig. 2 and Fig. 3, and a check of its
qualitative claims (§4.3) on the numbers.

Fig. 2: square reference (amplitude 1 rad, period 100 s; the paper does not print it), N = 30000.
Fig. 3: constant 1-rad reference, N = 300000. Both for Q1 ∈ {1e2, 1e8, 1e9}, with the paper's
recursion (``--method paper``, default) and/or the exact optimum (``--method exact``).

Claims checked (the paper: "by increasing the value of Q1 the steady state error increases and
the maximal temperature value decreases"; "for Q1 = 1e9 the settling time is greater"):

- peak temperature decreases with Q1;
- steady-state error increases with Q1 — mean |θ_l − r| over the settled part: for Fig. 3 the
  samples in [N/2, 0.99 N) (the last 1 % is the terminal phase of the finite horizon), for Fig. 2
  the samples between 60 % and 90 % of every half-period (a tracker that sees the future
  reference starts moving before the next edge);
- (Fig. 3 only, where the paper states it) settling time increases with Q1 — time until θ_l
  first comes within 2 % of the step of its final value (at 0.99 N). The final value, not the
  reference: with a steady-state error above 2 % a band around the reference is never reached.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from .evaluation import Scenario, Trajectory, evaluate, make_policies, suite
from .io import atomic_save, atomic_write_text

__all__ = ["figure_scenarios", "claim_metrics", "check_claims", "plot_figure", "register"]

METHODS = ("paper", "exact")


def figure_scenarios(figure: int, horizon: int | None = None) -> list[Scenario]:
    scen = suite(f"fig{figure}")
    if horizon is not None:
        scen = [Scenario(s.name, s.group, {**s.env_kwargs, "episode_steps": horizon}, s.seed) for s in scen]
    return scen


def _settling_time(y: np.ndarray, start: int, stop: int, size: float, dt: float) -> float:
    """Seconds after ``start`` until ``y`` first comes within ``2 %·|size|`` of ``y[stop − 1]``."""
    inside = np.flatnonzero(np.abs(y[start:stop] - y[stop - 1]) <= 0.02 * abs(size))
    return float(inside[0] * dt)


def claim_metrics(traj: Trajectory, figure: int, dt: float) -> dict[str, float]:
    """Peak temperature, steady-state error and settling time of one run (module docstring)."""
    y = traj.Z[:, 3]
    e = y - traj.r[: traj.Z.shape[0]]
    N = traj.U.shape[0]
    if figure == 3:
        ss = float(np.mean(np.abs(e[N // 2 : int(0.99 * N)])))
        settle = _settling_time(y, 0, int(0.99 * N), traj.r[0] - y[0], dt)
        return {"peak_temperature": float(traj.Z[:, 5].max()), "steady_state_error": ss, "settling_time": settle}
    r = traj.r[: N + 1]
    edges = np.flatnonzero(np.diff(r) != 0) + 1
    bounds = np.concatenate([[0], edges, [N + 1]])
    ss_parts = [np.abs(e[a + int(0.6 * (b - a)) : a + int(0.9 * (b - a))]) for a, b in zip(bounds[:-1], bounds[1:])]
    ss = float(np.mean(np.concatenate(ss_parts)))
    return {"peak_temperature": float(traj.Z[:, 5].max()), "steady_state_error": ss}


def check_claims(per_q1: dict[float, dict[str, float]]) -> dict[str, dict[str, Any]]:
    """Monotonicity of the claims over increasing Q1: each entry has the values and ``holds``."""
    q1s = sorted(per_q1)
    out = {}
    for key, direction in (("peak_temperature", "decreases"), ("steady_state_error", "increases"),
                           ("settling_time", "increases")):
        if key not in per_q1[q1s[0]]:
            continue
        vals = [per_q1[q][key] for q in q1s]
        if direction == "decreases":
            holds = all(a > b for a, b in zip(vals, vals[1:]))
        else:
            holds = all(a < b for a, b in zip(vals, vals[1:]))
        out[key] = {"claim": f"{key} {direction} with Q1", "values": dict(zip([f"{q:g}" for q in q1s], vals)),
                    "holds": bool(holds)}
    return out


def plot_figure(path: Path, figure: int, runs: dict[str, dict[float, Trajectory]], dt: float) -> None:
    """Load position (with the reference) and winding temperature against time, one line per Q1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(6.5 * len(runs), 6.5), sharex=True, squeeze=False)
    colors = {1e2: "tab:blue", 1e8: "tab:orange", 1e9: "tab:green"}
    for col, (method, per_q1) in enumerate(runs.items()):
        ax_pos, ax_tmp = axes[0, col], axes[1, col]
        first = next(iter(per_q1.values()))
        n = first.Z.shape[0]
        step = max(1, n // 20000)  # plot at most ~20000 points per line
        t = np.arange(n)[::step] * dt
        ax_pos.plot(t, first.r[:n:step], "k--", lw=1.0, label="reference $r$")
        for q1, tr in per_q1.items():
            ax_pos.plot(t, tr.Z[::step, 3], color=colors.get(q1), lw=1.2, label=f"$Q_1$ = {q1:g}")
            ax_tmp.plot(t, tr.Z[::step, 5], color=colors.get(q1), lw=1.2, label=f"$Q_1$ = {q1:g}")
        ax_pos.set_ylabel("load position $\\theta_l$ (rad)")
        ax_tmp.set_ylabel("winding temperature above ambient $d$ (K)")
        ax_tmp.set_xlabel("time (s)")
        ax_pos.set_title(f"{method} LQT")
        for ax in (ax_pos, ax_tmp):
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
    ref = "square reference, amplitude 1 rad, period 100 s" if figure == 2 else "constant 1-rad reference"
    fig.suptitle(f"Fig. {figure} reproduced: {ref}, N = {n - 1} (T$_s$ = {dt} s)")
    fig.tight_layout()
    atomic_save(path, lambda p: fig.savefig(p, dpi=110, format="png"), suffix=".png")
    plt.close(fig)


def reproduce(figure: int, methods: list[str], horizon: int | None = None, progress: bool = False):
    scen = figure_scenarios(figure, horizon)
    pols = make_policies(methods)
    res = evaluate(scen, pols, keep_trajectories=[s.name for s in scen], progress=progress)
    runs: dict[str, dict[float, Trajectory]] = {m: {} for m in methods}
    for s in scen:
        for m in methods:
            runs[m][s.env_kwargs["Q1"]] = res["trajectories"][s.name][m]
    return scen, res, runs


def run(args: argparse.Namespace) -> int:
    from .cli import CLIError

    if args.horizon is not None and args.horizon < 10:
        raise CLIError(f"--horizon must be >= 10 steps, got {args.horizon}")
    t0 = time.perf_counter()
    scen, res, runs = reproduce(args.figure, args.method, args.horizon, progress=not args.no_progress)
    dt = 0.01
    out = Path(args.out)
    png = out / f"fig{args.figure}.png"
    plot_figure(png, args.figure, runs, dt)
    report: dict[str, Any] = {
        "command": f"ema-degradation reproduce --figure {args.figure} --method {' '.join(args.method)}"
                   + (f" --horizon {args.horizon}" if args.horizon else ""),
        "scenarios": [s.as_dict() for s in scen],
        "claims": {},
    }
    for m in args.method:
        per_q1 = {q1: claim_metrics(tr, args.figure, dt) for q1, tr in runs[m].items()}
        report["claims"][m] = check_claims(per_q1)
    atomic_write_text(out / f"fig{args.figure}_claims.json", json.dumps(report, indent=1, default=float) + "\n")
    print(f"Fig. {args.figure}: wrote {png} and {out / f'fig{args.figure}_claims.json'}")
    for m, claims in report["claims"].items():
        print(f"\n{m} LQT — the paper's claims (§4.3), Q1 = 1e2 → 1e8 → 1e9:")
        for c in claims.values():
            vals = " → ".join(f"{v:.4g}" for v in c["values"].values())
            print(f"  {'HOLDS ' if c['holds'] else 'FAILS '} {c['claim']:42s} {vals}")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="the paper's Fig. 2 / Fig. 3 and a check of its claims",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--figure", type=int, choices=(2, 3), required=True, help="which figure")
    p.add_argument("--method", nargs="+", choices=METHODS, default=["paper", "exact"],
                   help="controllers to plot (default: paper exact)")
    p.add_argument("--out", "-o", default="results/reproduce", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--horizon", type=int, metavar="N", help="shorter horizon than the paper's (smoke runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
