"""The operating envelope of ``EMADegradation-v0`` and the observation bounds derived from it.

The envelope is the box ``|z_i| ≤ envelope_i`` outside which an episode terminates. For the plant
states it is :data:`ENVELOPE_MARGIN` times the worst sampled state reachable from the
random-initial-state box with ``|u_k| ≤ action_limit``: by linearity

    |x_k[i]| ≤ action_limit · Σ_j |A1^j B1|_i  +  max over the box's vertices of |A1^k x_0|_i,

both parts computed here (the first by :meth:`EMAModel.impulse_l1_gains`, an upper bound for any
``dt``), so that an admissible run never leaves it: only a non-finite state, the winding failure
``d > failure_temperature`` or a user ``x0`` far outside the box ends an episode early. For ``d``
the bound is the failure threshold. The observation box is twice the envelope (docs/model.md §1).
"""

from __future__ import annotations

import numpy as np

from .model import EMAModel, abs_quadrature

__all__ = ["ENVELOPE_MARGIN", "operating_envelope", "observation_bounds", "max_temperature_step"]

#: The envelope is this factor times the worst-case sampled state.
ENVELOPE_MARGIN = 2.0


#: Envelopes computed so far, by the plant matrices and arguments they depend on (at most
#: :data:`_CACHE_SIZE`; a run's configurations share a few models, so each is computed once).
_CACHE: dict[tuple, np.ndarray] = {}
_CACHE_SIZE = 256


def operating_envelope(model: EMAModel, action_limit: float, init: dict[str, float], d_fail: float) -> np.ndarray:
    """Termination bounds on ``z`` (6,): module docstring; ``init`` holds the half-widths
    ``theta`` and ``omega`` of the random initial state. Computed once per distinct plant
    (``A1``, ``B1``) and arguments; a new array each call."""
    key = (model.A1.tobytes(), model.B1.tobytes(), model.params, float(action_limit), float(init["theta"]),
           float(init["omega"]), float(d_fail))
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = _operating_envelope(model, action_limit, init, d_fail)
    return _CACHE[key].copy()


def _operating_envelope(model: EMAModel, action_limit: float, init: dict[str, float], d_fail: float) -> np.ndarray:
    forced = action_limit * model.impulse_l1_gains()
    p = model.params
    ratio = p.N_cl * p.N_cm  # θ_m = N_cl·N_cm·θ_l: the coupling spring unloaded
    free = np.zeros(5)
    th, om = init["theta"], init["omega"]
    if th > 0 or om > 0:
        X = np.array(
            [[0.0, ratio * s1 * th, ratio * s2 * om, s1 * th, s2 * om] for s1 in (-1, 1) for s2 in (-1, 1)]
        )
        A1T = model.A1.T
        for _ in range(20000):
            free = np.maximum(free, np.abs(X).max(axis=0))
            X = X @ A1T
            if np.abs(X).max() < 1e-9 * max(1e-300, free.max()):
                break
    env = np.empty(6)
    env[:5] = ENVELOPE_MARGIN * (forced + free)
    env[5] = d_fail
    return env


def max_temperature_step(model: EMAModel, envelope: np.ndarray, action_limit: float) -> float:
    """Bound on ``|d_{k+1} − d_k|`` over one sample from any ``|z_k| ≤ envelope``, ``|u_k| ≤ action_limit``,
    for either thermal model (the larger of the two bounds), so that the observation space does not
    depend on ``thermal_model`` and an agent trained on one model can be evaluated on the other.

    ``"linear"``: ``Δd = E z + B2 u``. ``"abs"``: ``Δd = (A4 − 1) d + Σ_j w_j |i_m(s_j)|`` (the
    quadrature of :func:`ema_env.model.abs_quadrature`) with ``|i_m(s_j)| ≤ |ix_j|·|x| + |iu_j|·|u|``.
    """
    linear = float(np.abs(model.E[0]) @ envelope + abs(model.B2[0, 0]) * action_limit)
    _, ix, iu, iw = abs_quadrature(model.params, model.dt, model.abs_panels, model.abs_nodes)
    i_max = np.abs(ix).T @ envelope[:5] + np.abs(iu) * action_limit
    return max(linear, float(abs(model.A4[0, 0] - 1.0) * envelope[5] + i_max @ np.abs(iw)))


def observation_bounds(model: EMAModel, envelope: np.ndarray, action_limit: float, preview_steps: int) -> np.ndarray:
    """Symmetric bounds of the observation ``[z, r_k … r_{k+H}]`` (7 + H,): twice the envelope for
    ``z``, the load-position envelope for the reference samples. The step that ends an episode by
    winding failure starts inside the envelope and overshoots ``failure_temperature`` by up to one
    sample's heating: its observation stays in the space."""
    high = np.concatenate([ENVELOPE_MARGIN * envelope, np.full(1 + preview_steps, envelope[3])])
    high[5] = max(high[5], envelope[5] + max_temperature_step(model, envelope, action_limit))
    return high
