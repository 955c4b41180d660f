"""Validated configuration of ``EMADegradation-v0``, shared by the single and the vector env.

:func:`make_config` turns the keyword arguments of ``gym.make("EMADegradation-v0", ...)`` into an
:class:`EnvConfig`: the model, the weights, the reference specification, the operating envelope
and the spaces. It is the only place where those arguments are checked (SPEC §5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from .cost import CostWeights, make_weights
from .model import EMAModel, abs_quadrature
from .params import PARAMETER_NAMES, EMAParameters
from .references import REFERENCE_NAMES, check_reference_kwargs, generate_reference, reference_peak

__all__ = ["EnvConfig", "make_config", "INITIAL_STATES", "INIT_DEFAULTS"]

INITIAL_STATES = ("rest", "random")
#: Half-widths of the uniform random initial state (``initial_state="random"``): load position
#: ``theta`` (rad), load speed ``omega`` (rad/s) and temperature ``d`` (K, drawn in [0, d]).
INIT_DEFAULTS: dict[str, float] = {"theta": 1.0, "omega": 1.0, "d": 0.0}

#: Default action scale (rad): the exact LQT at the default ``Q1 = 1e8`` on the default
#: ``random_steps`` references peaks near 10 rad; on the paper's 1-rad scenarios it peaks at
#: 48.7 rad with ``Q1 = 1e2`` (8.3 rad at 1e8, 3.3 rad at 1e9). 50 rad covers all of them.
DEFAULT_ACTION_LIMIT = 50.0
#: Default winding failure threshold (K above ambient). The paper's Fig. 3 scenario (constant
#: 1-rad reference, N = 300000, T0 = +1e-3) ends near 11 K under the LQT; class-F insulation
#: allows about 115 K over a 40 °C ambient.
DEFAULT_FAILURE_TEMPERATURE = 100.0
#: The envelope is this factor times the worst-case sampled state (see ``_envelope``).
ENVELOPE_MARGIN = 2.0


def _positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _positive_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class EnvConfig:
    """Everything an ``EMADegradation-v0`` instance needs, validated."""

    task: str
    model: EMAModel
    weights: CostWeights
    episode_steps: int
    preview_steps: int
    reference_name: str | None  # None: user array (or regulate: zero)
    reference_kwargs: dict[str, float]
    reference_array: np.ndarray | None  # user samples, float64 (L,)
    action_limit: float
    terminal_cost: bool
    failure_temperature: float
    initial_state: str
    init_kwargs: dict[str, float]
    observation_dtype: type
    envelope: np.ndarray  # (6,) termination bounds |z_i| <= envelope_i (d: failure threshold)
    obs_high: np.ndarray  # (6 + 1 + H,) observation Box bounds (symmetric)
    kwargs: dict[str, Any] = field(default_factory=dict)  # as given, for the record

    @property
    def obs_dim(self) -> int:
        return 6 + 1 + self.preview_steps

    def observation_space(self) -> spaces.Box:
        high = self.obs_high.astype(self.observation_dtype)
        return spaces.Box(-high, high, dtype=self.observation_dtype)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    # ---------------------------------------------------------------- episode data
    def draw_reference(self, rng: np.random.Generator) -> np.ndarray:
        """Reference samples ``r_0 … r_{N+H}`` (float64, length ``N + 1 + H``) for one episode.

        Beyond the user array's end the last sample is held; the named generators simply run
        on past ``N``. The regulator's reference is zero.
        """
        n = self.episode_steps + 1 + self.preview_steps
        if self.task == "regulate":
            return np.zeros(n)
        if self.reference_array is not None:
            a = self.reference_array
            if a.size >= n:
                return a[:n].copy()
            return np.concatenate([a, np.full(n - a.size, a[-1])])
        r = generate_reference(self.reference_name, n, self.model.dt, rng, self.reference_kwargs)
        self._check_reference_bounds(r, "reference")
        return r

    def _check_reference_bounds(self, r: np.ndarray, name: str) -> None:
        lim = self.obs_high[6]
        bad = np.abs(r) > lim
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ValueError(
                f"{name} sample {k} = {r[k]!r} lies outside the load-position envelope "
                f"±{lim:.6g} rad allowed by action_limit={self.action_limit} "
                "(raise action_limit or shrink the reference)"
            )

    def draw_initial_state(self, rng: np.random.Generator, options: dict[str, Any] | None) -> np.ndarray:
        """``z_0`` from the reset ``options`` (``x0``, ``d0``, ``initial_state``) or the default."""
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = set(options) - {"x0", "d0", "initial_state"}
        if unknown:
            raise ValueError(
                f"reset options {sorted(unknown)} not accepted; accepted: "
                "['d0', 'initial_state', 'x0']"
            )
        mode = options.get("initial_state", self.initial_state)
        if mode not in INITIAL_STATES:
            raise ValueError(f"options['initial_state'] must be one of {INITIAL_STATES}, got {mode!r}")
        z0 = np.zeros(6)
        if mode == "random":
            p = self.model.params
            ratio = p.N_cl * p.N_cm  # θ_m = N_cl·N_cm·θ_l: the coupling spring unloaded
            th = rng.uniform(-self.init_kwargs["theta"], self.init_kwargs["theta"])
            om = rng.uniform(-self.init_kwargs["omega"], self.init_kwargs["omega"])
            z0[:5] = [0.0, ratio * th, ratio * om, th, om]
            z0[5] = rng.uniform(0.0, self.init_kwargs["d"]) if self.init_kwargs["d"] > 0 else 0.0
        if "x0" in options:
            x0 = np.asarray(options["x0"], dtype=np.float64)
            if x0.shape != (5,) or not np.all(np.isfinite(x0)):
                raise ValueError(
                    "options['x0'] must be 5 finite numbers [i_m, θ_m, ω_m, θ_l, ω_l], got "
                    f"{options['x0']!r}"
                )
            z0[:5] = x0
        if "d0" in options:
            d0 = np.asarray(options["d0"], dtype=np.float64)
            if d0.size != 1 or not np.all(np.isfinite(d0)):
                raise ValueError(f"options['d0'] must be one finite number (K), got {options['d0']!r}")
            z0[5] = float(d0.reshape(()))
        outside = np.abs(z0) > self.envelope
        if np.any(outside):
            i = int(np.argmax(outside))
            raise ValueError(
                f"initial state component {i} = {z0[i]!r} lies outside the operating envelope "
                f"±{self.envelope[i]:.6g}; the envelope is {self.envelope.tolist()}"
            )
        return z0

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (for results files)."""
        return {
            "task": self.task,
            "episode_steps": self.episode_steps,
            "preview_steps": self.preview_steps,
            "reference": self.reference_name if self.reference_array is None else "array",
            "reference_kwargs": self.reference_kwargs,
            "action_limit": self.action_limit,
            "terminal_cost": self.terminal_cost,
            "failure_temperature": self.failure_temperature,
            "initial_state": self.initial_state,
            "init_kwargs": self.init_kwargs,
            "thermal_model": self.model.thermal_model,
            "dt": self.model.dt,
            "params": self.model.params.as_dict(),
            "weights": self.weights.as_dict(),
            "observation_dtype": np.dtype(self.observation_dtype).name,
        }


def _envelope(model: EMAModel, action_limit: float, init: dict[str, float], d_fail: float):
    """Termination bounds on ``z``: ``ENVELOPE_MARGIN`` × the worst sampled state.

    From an initial state in the random-init box and with ``|u_k| ≤ action_limit``, linearity
    gives ``|x_k[i]| ≤ action_limit·Σ_j|A1^j B1|_i + max over the box's vertices of
    |A1^k x_0|_i``; both parts are computed here, so an admissible run never leaves the
    envelope: only a non-finite state or the winding failure ``d > failure_temperature`` ends
    an episode early (and a user ``x0`` far outside the box).
    """
    forced = action_limit * model.impulse_l1_gains()
    p = model.params
    ratio = p.N_cl * p.N_cm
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


def _max_temperature_step(model: EMAModel, envelope: np.ndarray, action_limit: float) -> float:
    """Bound on ``|d_{k+1} − d_k|`` over one sample from any ``|z_k| ≤ envelope``, ``|u_k| ≤ action_limit``,
    for either thermal model (the larger of the two bounds), so that the observation space does not
    depend on ``thermal_model`` and an agent trained on one model can be evaluated on the other.

    ``"linear"``: ``Δd = E z + B2 u``. ``"abs"``: ``Δd = (A4 − 1) d + Σ_j w_j |i_m(s_j)|`` (the
    quadrature of :func:`ema_env.model.abs_quadrature`) with ``|i_m(s_j)| ≤ |ix_j|·|x| + |iu_j|·|u|``.
    """
    linear = float(np.abs(model.E[0]) @ envelope + abs(model.B2[0, 0]) * action_limit)
    _, ix, iu, iw = abs_quadrature(model.params, model.dt, model.abs_panels, model.abs_nodes)
    i_max = np.abs(ix).T @ envelope[:5] + np.abs(iu) * action_limit
    return max(linear, float(abs(model._a4 - 1.0) * envelope[5] + i_max @ np.abs(iw)))


def make_config(
    task: str = "track",
    Q: Any = None,
    R: Any = 1.0,
    Q1: Any = 1e8,
    S_N: Any = None,
    P_N: Any = None,
    reference: Any = None,
    reference_kwargs: dict[str, Any] | None = None,
    episode_steps: int = 3000,
    thermal_model: str = "linear",
    dt: float = 0.01,
    action_limit: float = DEFAULT_ACTION_LIMIT,
    terminal_cost: bool = False,
    preview_steps: int = 0,
    failure_temperature: float = DEFAULT_FAILURE_TEMPERATURE,
    initial_state: str | None = None,
    init_kwargs: dict[str, Any] | None = None,
    observation_dtype: Any = np.float32,
    params: EMAParameters | None = None,
    A2c: Any = None,
    render_mode: str | None = None,
    **param_overrides: Any,
) -> EnvConfig:
    """Validate the keyword arguments of ``EMADegradation-v0`` (see the env's docstring).

    Raises:
        ValueError: any invalid value, naming the argument and what it accepts.
        TypeError: an unknown keyword argument.
    """
    given = dict(
        task=task, Q=Q, R=R, Q1=Q1, S_N=S_N, P_N=P_N, reference=reference,
        reference_kwargs=reference_kwargs, episode_steps=episode_steps,
        thermal_model=thermal_model, dt=dt, action_limit=action_limit,
        terminal_cost=terminal_cost, preview_steps=preview_steps,
        failure_temperature=failure_temperature, initial_state=initial_state,
        init_kwargs=init_kwargs, observation_dtype=observation_dtype, **param_overrides,
    )
    unknown = set(param_overrides) - set(PARAMETER_NAMES)
    if unknown:
        raise TypeError(
            f"EMADegradation-v0 got unknown keyword argument(s) {sorted(unknown)}; model "
            f"parameters are {list(PARAMETER_NAMES)}"
        )
    if render_mode is not None:
        raise ValueError(f"render_mode must be None (EMADegradation-v0 does not render), got {render_mode!r}")
    if task not in ("track", "regulate"):
        raise ValueError(f"task must be 'track' or 'regulate', got {task!r}")
    if params is None:
        params = EMAParameters()
    elif not isinstance(params, EMAParameters):
        raise ValueError(f"params must be an EMAParameters, got {type(params).__name__}")
    if param_overrides:
        params = params.replace(**param_overrides)
    model = EMAModel(params, dt=dt, thermal_model=thermal_model, A2c=A2c)
    if Q is None:
        Q = 4000.0
    weights = make_weights(task, Q=Q, R=R, Q1=Q1, S_N=S_N, P_N=P_N)
    episode_steps = _positive_int("episode_steps", episode_steps)
    preview_steps = _positive_int("preview_steps", preview_steps, minimum=0)
    action_limit = _positive_float("action_limit", action_limit)
    failure_temperature = _positive_float("failure_temperature", failure_temperature)
    if not isinstance(terminal_cost, (bool, np.bool_)):
        raise ValueError(f"terminal_cost must be True or False, got {terminal_cost!r}")
    try:
        obs_dtype = np.dtype(observation_dtype).type
    except TypeError:
        obs_dtype = None
    if obs_dtype not in (np.float32, np.float64):
        raise ValueError(f"observation_dtype must be float32 or float64, got {observation_dtype!r}")
    if initial_state is None:
        initial_state = "rest" if task == "track" else "random"
    if initial_state not in INITIAL_STATES:
        raise ValueError(f"initial_state must be one of {INITIAL_STATES}, got {initial_state!r}")
    init = dict(INIT_DEFAULTS)
    if init_kwargs is not None:
        if not isinstance(init_kwargs, dict):
            raise ValueError(f"init_kwargs must be a dict, got {type(init_kwargs).__name__}")
        bad = set(init_kwargs) - set(INIT_DEFAULTS)
        if bad:
            raise ValueError(f"init_kwargs {sorted(bad)} not accepted; accepted: {sorted(INIT_DEFAULTS)}")
        for key, value in init_kwargs.items():
            if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
                    or not math.isfinite(value) or value < 0):
                raise ValueError(f"init_kwargs[{key!r}] must be a finite number >= 0, got {value!r}")
            init[key] = float(value)
    if init["d"] > failure_temperature:
        raise ValueError(
            f"init_kwargs['d'] ({init['d']}) must not exceed failure_temperature ({failure_temperature})"
        )

    envelope = _envelope(model, action_limit, init, failure_temperature)
    obs_high = np.concatenate([ENVELOPE_MARGIN * envelope, np.full(1 + preview_steps, envelope[3])])
    # The step that ends an episode by winding failure starts inside the envelope and overshoots
    # failure_temperature by up to one sample's heating: its observation must stay in the space.
    obs_high[5] = max(obs_high[5], envelope[5] + _max_temperature_step(model, envelope, action_limit))

    ref_name: str | None = None
    ref_kwargs: dict[str, float] = {}
    ref_array: np.ndarray | None = None
    if task == "regulate":
        if reference is not None:
            raise ValueError("reference is not used with task='regulate' (the reference is zero); leave it None")
        if reference_kwargs:
            raise ValueError("reference_kwargs is not used with task='regulate'; leave it None")
    elif reference is None or isinstance(reference, str):
        ref_name = "random_steps" if reference is None else reference
        if ref_name not in REFERENCE_NAMES:
            raise ValueError(f"reference must be one of {REFERENCE_NAMES} or an array, got {reference!r}")
        ref_kwargs = check_reference_kwargs(ref_name, reference_kwargs, model.dt)
    else:
        if reference_kwargs:
            raise ValueError("reference_kwargs applies to a named reference, not to an array")
        try:
            ref_array = np.array(reference, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"reference must be one of {REFERENCE_NAMES} or an array of numbers, got {type(reference).__name__}"
            ) from None
        if ref_array.ndim == 2 and ref_array.shape[1] == 1:
            ref_array = ref_array[:, 0]
        if ref_array.ndim != 1:
            raise ValueError(f"reference array must have shape (L,) or (L, 1), got {np.shape(reference)}")
        if ref_array.size < episode_steps + 1:
            raise ValueError(
                f"reference array is too short: {ref_array.size} samples, episode_steps + 1 = "
                f"{episode_steps + 1} needed"
            )
        if not np.all(np.isfinite(ref_array)):
            raise ValueError("reference array must be finite (no NaN or inf)")
        ref_array.setflags(write=False)

    cfg = EnvConfig(
        task=task, model=model, weights=weights, episode_steps=episode_steps,
        preview_steps=preview_steps, reference_name=ref_name, reference_kwargs=ref_kwargs,
        reference_array=ref_array, action_limit=action_limit, terminal_cost=bool(terminal_cost),
        failure_temperature=failure_temperature, initial_state=initial_state, init_kwargs=init,
        observation_dtype=obs_dtype, envelope=envelope, obs_high=obs_high, kwargs=given,
    )
    if ref_array is not None:
        cfg._check_reference_bounds(ref_array, "reference")
    elif ref_name is not None:
        peak = reference_peak(ref_name, ref_kwargs)
        if peak > cfg.obs_high[6]:
            raise ValueError(
                f"reference={ref_name!r} with reference_kwargs {ref_kwargs} reaches |r| = {peak:.6g} rad, "
                f"outside the load-position envelope ±{cfg.obs_high[6]:.6g} rad allowed by "
                f"action_limit={action_limit} (raise action_limit or shrink the reference)"
            )
    return cfg
