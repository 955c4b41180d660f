"""Trajectory plots: load position (with the reference) and winding temperature against time, one
line per run. ``compare`` draws one panel pair per scenario (a line per policy), ``reproduce`` one
per method (a line per ``Q1``): both through :func:`plot_trajectories`.

Figures are built with :class:`matplotlib.figure.Figure` directly (no ``pyplot``), so a library
call never switches the caller's matplotlib backend, and saved atomically.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..io import atomic_save
from .rollout import Episode, Trace

__all__ = ["plot_trajectories", "MAX_POINTS"]

#: At most this many points per line (long episodes are decimated for the plot only).
MAX_POINTS = 20_000


def plot_trajectories(
    path: str | Path,
    panels: Mapping[str, Mapping[str, Episode | Trace]],
    dt: float,
    title: str,
    colors: Mapping[str, str] | None = None,
    dpi: int = 100,
) -> Path:
    """One column per panel (``{panel title: {line label: episode}}``): the load position θ_l with
    the reference (dashed) above, the winding temperature d below; time axis ``k · dt`` s.
    A panel's lines are decimated alike, every ``max(1, T_1 // MAX_POINTS)``-th sample of its
    first line's ``T_1`` states; a panel of :class:`~train.evaluation.rollout.Trace` (episodes
    thinned already, the evaluation's ``trajectory_points``) draws their points, which are the
    same for traces of whole episodes thinned to ``MAX_POINTS``. Written as a PNG, atomically;
    returns ``path``.

    Raises:
        ValueError: a panel whose traces were thinned with different strides, or mixes traces
            and episodes.
    """
    path = Path(path)
    n = len(panels)
    fig = Figure(figsize=(10 if n == 1 else 6.5 * n, 6.5))
    axes = fig.subplots(2, n, sharex=True, squeeze=False)
    for col, (panel, runs) in enumerate(panels.items()):
        ax_pos, ax_tmp = axes[0, col], axes[1, col]
        lines, step = _decimated(panel, runs)
        first = next(iter(lines))
        t = np.arange(first[0])[::step] * dt
        ax_pos.plot(t, first[1][: t.size], "k--", lw=1.2, label="reference")
        for (length, _, Z), label in zip(lines, runs):
            tt = np.arange(length)[::step] * dt
            color = None if colors is None else colors.get(label)
            ax_pos.plot(tt, Z[:, 3], lw=1.0, color=color, label=label)
            ax_tmp.plot(tt, Z[:, 5], lw=1.0, color=color, label=label)
        ax_pos.set_ylabel("load position $\\theta_l$ (rad)")
        ax_tmp.set_ylabel("winding temperature above ambient $d$ (K)")
        ax_tmp.set_xlabel("time (s)")
        if n > 1:
            ax_pos.set_title(panel)
        for ax in (ax_pos, ax_tmp):
            ax.grid(True, alpha=0.3)
        ax_pos.legend(loc="best", fontsize=7, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    atomic_save(path, lambda p: fig.savefig(p, dpi=dpi, format="png"), suffix=".png")
    return path


def _decimated(panel: str, runs: Mapping[str, Episode | Trace]) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], int]:
    """Each line's ``(states in its episode, references, states)`` as drawn, and the panel's step
    (:func:`plot_trajectories`).

    Raises:
        ValueError: traces of different strides, or traces and episodes in one panel.
    """
    kinds = {isinstance(ep, Trace) for ep in runs.values()}
    if len(kinds) > 1:
        raise ValueError(f"panel {panel!r}: mixes thinned traces and whole episodes")
    if kinds == {True}:
        strides = {ep.stride for ep in runs.values()}
        if len(strides) > 1:
            raise ValueError(f"panel {panel!r}: traces thinned with different strides {sorted(strides)}")
        return [(ep.length, ep.r, ep.Z) for ep in runs.values()], strides.pop()
    step = max(1, next(iter(runs.values())).Z.shape[0] // MAX_POINTS)
    return [(ep.Z.shape[0], ep.r[:: step], ep.Z[::step]) for ep in runs.values()], step
