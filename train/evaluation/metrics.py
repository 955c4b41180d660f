"""Metrics of an episode and their summaries: what answers "how do these policies trade tracking
against winding wear?".

Per policy and scenario (:func:`episode_metrics`): ``J`` and its terms ``J_tracking``,
``J_input``, ``J_degradation`` (terminal parts included), ``rmse`` (tracking RMSE of θ_l over
k = 0…T, rad; for the regulator the RMSE of ``‖x‖``), ``peak_temperature`` and
``final_temperature`` (K above ambient), ``sum_dd2`` (``Σ Δd_k²``, K²), ``input_energy``
(``Σ u_k² dt``, rad²·s), ``life_consumed`` (the fraction of the winding insulation's rated life
that the episode's heating consumes beyond ageing at ambient temperature: Montsinger's rule,
class F at a 40 °C ambient, :mod:`ema_env.insulation`), ``saturated_fraction`` (steps at ``|u| = action_limit``), ``ended_early``
(1 if the episode terminated before N) and ``steps``; for a policy that estimates the state
(``observation="output"``) ``est_rmse_<state>``, the RMSE of ``ẑ_{k|k} − z_k`` per component. :func:`ratio` divides two costs and says
``None`` (undefined) when the denominator is zero (``J* <= ZERO_COST``) or either is not finite;
:func:`undefined_ratio` says why.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ema_env.config import EnvConfig
from ema_env.insulation import InsulationModel, ageing_increment

from .rollout import Episode

#: The insulation of the ``life_consumed`` metric (class F, 40 °C ambient, 20 000 h).
DEFAULT_INSULATION = InsulationModel()

__all__ = ["METRICS", "SUMMARY_METRICS", "ZERO_COST", "episode_metrics", "ratio", "undefined_ratio", "summary_group",
           "summarise"]

#: The components of the state, for the estimation RMSE.
STATE_NAMES = ("i_m", "theta_m", "omega_m", "theta_l", "omega_l", "d")
ESTIMATION_METRICS = tuple(f"est_rmse_{s}" for s in STATE_NAMES)
METRICS = ("J", "J_tracking", "J_input", "J_degradation", "rmse", "peak_temperature", "final_temperature",
           "sum_dd2", "input_energy", "life_consumed", "saturated_fraction", "ended_early", "steps",
           *ESTIMATION_METRICS)
#: Metrics averaged per (policy, group) by :func:`summarise`.
SUMMARY_METRICS = ("J_ratio", "J_ratio_exact", "J", "J_star_gap", "rmse", "peak_temperature", "sum_dd2",
                   "input_energy", "life_consumed", "saturated_fraction", "ended_early")


def insulation_for(config: EnvConfig) -> InsulationModel:
    """:data:`DEFAULT_INSULATION` with the configuration's ``life_halving``: the insulation its
    ``life_consumed`` and ageing are measured with."""
    h = config.weights.life_halving
    return DEFAULT_INSULATION if h == DEFAULT_INSULATION.halving else replace(DEFAULT_INSULATION, halving=h)


def episode_metrics(ep: Episode, config: EnvConfig, insulation: InsulationModel | None = None) -> dict[str, float]:
    """The metrics of the module docstring for one episode run under ``config``. ``insulation``:
    default :data:`DEFAULT_INSULATION` with the configuration's ``life_halving``. With
    ``Q_life > 0`` also ``J_ageing`` (``Q_life · Σ Δa_k``, part of ``J``) and ``ageing`` (``Σ Δa_k``,
    s at ambient).

    Raises:
        FloatingPointError: a metric is inf or NaN (outside what the env's validation allows).
    """
    m = config.model
    T = ep.steps
    if insulation is None:
        insulation = insulation_for(config)
    J_tr = float(ep.tracking.sum()) + ep.terminal_tracking
    J_in = float(ep.input.sum())
    J_de = float(ep.degradation.sum()) + ep.terminal_degradation
    if config.task == "track":
        err = ep.Z[:, m.output_index] - ep.r[: T + 1]
    else:
        err = np.linalg.norm(ep.Z[:, :5], axis=1)
    limit = config.action_limit
    out = {
        "J": J_tr + J_in + J_de,
        "J_tracking": J_tr,
        "J_input": J_in,
        "J_degradation": J_de,
        "rmse": float(np.sqrt(np.mean(err**2))),
        "peak_temperature": float(ep.Z[:, 5].max()),
        "final_temperature": float(ep.Z[-1, 5]),
        "sum_dd2": float(np.sum(ep.delta_d**2)),
        "input_energy": float(np.sum(ep.U**2) * m.dt),
        "life_consumed": insulation.extra_consumed(ep.Z[1:, 5], m.dt),
        "saturated_fraction": float(np.mean(np.abs(ep.U) >= limit * (1 - 1e-12))) if T else 0.0,
        "ended_early": float(ep.terminated),
        "steps": float(T),
        **_estimation_rmse(ep),
    }
    if config.weights.Q_life > 0.0:
        ageing = float(ep.ageing.sum()) if ep.ageing is not None else float(
            np.sum(ageing_increment(ep.Z[1:, 5], m.dt, config.weights.life_halving)))
        out["ageing"] = ageing
        out["J_ageing"] = config.weights.Q_life * ageing
        out["J"] += out["J_ageing"]
    _check_finite(out)
    return out


def _check_finite(metrics: dict[str, float | None]) -> None:
    """The env's validated ranges (docs/model.md §5) keep every cost and state finite; a metric that
    is not is never reported as a number.

    Raises:
        FloatingPointError: naming the metrics that are inf or NaN.
    """
    bad = {k: v for k, v in metrics.items() if v is not None and not np.isfinite(v)}
    if bad:
        raise FloatingPointError(f"episode metrics not finite: {bad}; the episode left float64's range, which the "
                                 "validated ranges of the env's arguments should prevent")


def _estimation_rmse(ep: Episode) -> dict[str, float | None]:
    if ep.estimates is None or ep.estimates.shape[0] == 0:
        return {k: None for k in ESTIMATION_METRICS}
    err = ep.estimates - ep.Z[: ep.estimates.shape[0]]
    return {k: float(v) for k, v in zip(ESTIMATION_METRICS, np.sqrt(np.mean(err**2, axis=0)))}


#: Costs at most this large (absolute) are zero: the certified optimum's absolute accuracy there
#: (:func:`controllers.solve_optimal` measures its gap absolutely below it).
ZERO_COST = 1e-12


def ratio(num: float | None, den: float | None) -> float | None:
    """``num / den`` of two costs (``J / J*``), or ``None`` (undefined) if either is missing or not
    finite, or ``den`` is zero (``den <= ZERO_COST``: the optimum costs nothing, and no ratio
    measures a distance from it; no cost is negative)."""
    if num is None or den is None or not (np.isfinite(den) and np.isfinite(num)) or den <= ZERO_COST:
        return None
    return float(num) / float(den)


def undefined_ratio(J: float | None, J_star: float | None) -> str:
    """Why ``ratio(J, J_star)`` is undefined (``""`` if it is defined or ``J*`` is simply missing)."""
    if J_star is None or J is None:
        return ""
    if not (np.isfinite(J) and np.isfinite(J_star)):
        return f"J = {J!r}, J* = {J_star!r} not finite"
    if J_star <= ZERO_COST:
        return f"J* = {max(J_star, 0.0):.3g} (the optimum costs nothing; this policy's J = {J:.4g}): ratio undefined"
    return ""


def summary_group(row: dict[str, Any]) -> str:
    """The column a row is summarised in: its scenario, except that the held-out episodes are one
    group (one per ``Q1`` in the ``heldout_q1`` suite)."""
    return row["group"] if row["group"].startswith("heldout") else row["scenario"]


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean of each metric per (policy, group) (the held-out group averages its 20 episodes;
    ``J_ratio`` is the mean of the per-episode ratios). Rows of a policy that was not available
    for a scenario (``available`` false) are left out of the means; a group where it was never
    available gets ``None`` metrics and the reason."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["policy"], summary_group(r)), []).append(r)
    out = []
    for (policy, group), rs in groups.items():
        ok = [r for r in rs if r.get("available", True)]
        s: dict[str, Any] = {"policy": policy, "scenario": group, "episodes": len(ok)}
        for name in SUMMARY_METRICS:
            vals = [r[name] for r in ok if r.get(name) is not None]
            s[name] = float(np.mean(vals)) if vals else None
        reasons = sorted({r["unavailable"] for r in rs if not r.get("available", True)})
        s["unavailable"] = "; ".join(reasons) if reasons else ""
        out.append(s)
    return out
