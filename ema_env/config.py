"""Validated configuration of ``EMADegradation-v0``, shared by the single and the vector env.

:func:`make_config` turns the keyword arguments of ``gym.make("EMADegradation-v0", ...)`` into an
:class:`EnvConfig`: the model, the weights, the reference specification, the initial-state
distribution, the operating envelope and the spaces. It is built from small builders
(:func:`build_model`, :func:`ema_env.cost.make_weights`, :func:`build_reference`,
:func:`build_initial_state`, :func:`ema_env.envelope.operating_envelope`), each checking its own
arguments with the one set of validators in :mod:`ema_env.validate` (docs/model.md §5). An
``EnvConfig`` is the one description of a task: controllers, the evaluation and the training read
it (:func:`env_config` finds the one behind any env) rather than re-deriving it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from .cost import CostWeights, make_weights
from .envelope import observation_bounds, operating_envelope
from .insulation import DEFAULT_HALVING
from .model import EMAModel
from .params import PARAMETER_NAMES, EMAParameters
from .references import REFERENCE_NAMES, check_reference_kwargs, generate_reference, reference_peak
from .sensors import DEFAULT_SENSORS, SENSOR_NAMES, check_sensors, sensor_std
from .validate import (
    MAX_WEIGHT,
    boolean,
    choice,
    integer,
    mapping,
    memory,
    non_negative_real,
    not_text,
    positive_real,
    reference_samples,
)

__all__ = [
    "EnvConfig",
    "make_config",
    "env_config",
    "build_model",
    "build_reference",
    "build_initial_state",
    "build_measurement",
    "build_q1_range",
    "check_noise_range",
    "LOG10_Q1_BOUND",
    "OBSERVATIONS",
    "INITIAL_STATES",
    "INIT_DEFAULTS",
    "DEFAULT_ACTION_LIMIT",
    "DEFAULT_FAILURE_TEMPERATURE",
]

INITIAL_STATES = ("rest", "random")
#: With ``Q_life > 0``, ``failure_temperature / life_halving`` is at most this many halvings:
#: ``Q_life · dt · 2^{d/h}`` then stays below float64's largest number (2^900 ≈ 8e270, times
#: ``Q_life ≤ 1e12``) for every state the env does not terminate.
MAX_AGEING_EXPONENT = 900.0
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
    obs_high: np.ndarray  # (6 + 1 + H,) bounds of the full-state observation (symmetric)
    observation: str = "state"  # "state": [z, r window]; "output": [y, r window]
    sensors: tuple[str, ...] = ()  # the measured components (observation="output")
    sensor_std: np.ndarray | None = None  # (p,) measurement-noise σ per sensor
    process_std: float = 0.0  # σ_w (rad) of the disturbance at the plant input, per sample
    temperature_std: float = 0.0  # σ_d (K) of the disturbance of d, per sample
    q1_range: tuple[float, float] | None = None  # Q1 drawn per episode, log-uniform (None: weights.Q1)
    kwargs: dict[str, Any] = field(default_factory=dict)  # as given, for the record

    @property
    def obs_dim(self) -> int:
        measured = len(self.sensors) if self.observation == "output" else 6
        return measured + 1 + self.preview_steps + (1 if self.q1_range is not None else 0)

    @property
    def terminal_follows_q1(self) -> bool:
        """Whether an episode's ``P̄_N`` is its drawn ``Q1`` (``q1_range`` set, ``P_N`` not given)."""
        return self.q1_range is not None and self.kwargs.get("P_N") is None

    def draw_q1(self, rng: np.random.Generator) -> float:
        """An episode's ``Q1``: log-uniform in ``q1_range`` (drawn last at ``reset``, after the noise,
        so that the rest of the episode is that of the same seed without it; no draw when the range
        is a single value), else the weights' ``Q1``."""
        if self.q1_range is None:
            return float(self.weights.Q1[0, 0])
        low, high = self.q1_range
        if low == high:
            return float(low)
        return float(10.0 ** rng.uniform(np.log10(low), np.log10(high)))

    @property
    def noise_per_step(self) -> int:
        """Noise samples an episode draws per step (for the memory it needs)."""
        meas = len(self.sensors) if self.observation == "output" and np.any(self.sensor_std > 0) else 0
        return meas + (2 if self.process_std > 0 or self.temperature_std > 0 else 0)

    @property
    def has_noise(self) -> bool:
        """Whether episodes draw noise (measurement noise of an output observation, or process noise)."""
        measured = self.observation == "output" and self.sensor_std is not None and bool(np.any(self.sensor_std > 0))
        return measured or self.process_std > 0 or self.temperature_std > 0

    def observation_space(self) -> spaces.Box:
        high = self.obs_high
        if self.observation == "output":  # measured components: their bounds plus 8 σ of noise
            idx = [SENSOR_NAMES.index(s) for s in self.sensors]
            high = np.concatenate([high[idx] + 8.0 * self.sensor_std, high[6:]])
        if self.q1_range is not None:  # the last entry: log10 Q1 of the episode (a bound of every range)
            high = np.append(high, LOG10_Q1_BOUND)
        high = high.astype(self.observation_dtype)
        return spaces.Box(-high, high, dtype=self.observation_dtype)

    def draw_noise(self, rng: np.random.Generator) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The episode's noise, drawn after the reference and the initial state: measurement noise
        ``v_0 … v_N`` ((N + 1, p), observation="output") and process noise ``[w_k, w_d,k]`` for
        ``k < N`` ((N, 2)); ``None`` for what is switched off (nothing is drawn then)."""
        N = self.episode_steps
        meas = proc = None
        if self.observation == "output" and np.any(self.sensor_std > 0):
            meas = rng.standard_normal((N + 1, len(self.sensors))) * self.sensor_std
        if self.process_std > 0 or self.temperature_std > 0:
            proc = rng.standard_normal((N, 2)) * np.array([self.process_std, self.temperature_std])
        return meas, proc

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
        self.check_reference_bounds(r)
        return r

    def check_reference_bounds(self, r: np.ndarray, name: str = "reference") -> None:
        """``ValueError`` if a sample of ``r`` lies outside the load-position envelope."""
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
        mode = choice("options['initial_state']", options.get("initial_state", self.initial_state), INITIAL_STATES)
        z0 = np.zeros(6)
        if mode == "random":
            p = self.model.params
            ratio = p.N_cl * p.N_cm  # θ_m = N_cl·N_cm·θ_l: the coupling spring unloaded
            th = rng.uniform(-self.init_kwargs["theta"], self.init_kwargs["theta"])
            om = rng.uniform(-self.init_kwargs["omega"], self.init_kwargs["omega"])
            z0[:5] = [0.0, ratio * th, ratio * om, th, om]
            z0[5] = rng.uniform(0.0, self.init_kwargs["d"]) if self.init_kwargs["d"] > 0 else 0.0
        if "x0" in options:
            not_text("options['x0']", options["x0"], "5 finite numbers [i_m, θ_m, ω_m, θ_l, ω_l]")
            x0 = np.asarray(options["x0"], dtype=np.float64)
            if x0.shape != (5,) or not np.all(np.isfinite(x0)):
                raise ValueError(
                    "options['x0'] must be 5 finite numbers [i_m, θ_m, ω_m, θ_l, ω_l], got "
                    f"{options['x0']!r}"
                )
            z0[:5] = x0
        if "d0" in options:
            not_text("options['d0']", options["d0"], "one finite number (K)")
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
            "observation": self.observation,
            "sensors": list(self.sensors),
            "sensor_std": None if self.sensor_std is None else self.sensor_std.tolist(),
            "process_std": self.process_std,
            "temperature_std": self.temperature_std,
            "q1_range": None if self.q1_range is None else list(self.q1_range),
        }


def build_model(
    params: EMAParameters | None = None,
    param_overrides: dict[str, Any] | None = None,
    dt: Any = 0.01,
    thermal_model: str = "linear",
    A2c: Any = None,
) -> EMAModel:
    """The model from ``params`` (default Table 1) with fields overridden by name.

    Raises:
        TypeError: an unknown parameter name. ValueError: a bad value (see :class:`EMAModel`).
    """
    overrides = dict(param_overrides or {})
    unknown = set(overrides) - set(PARAMETER_NAMES)
    if unknown:
        raise TypeError(
            f"EMADegradation-v0 got unknown keyword argument(s) {sorted(unknown)}; model "
            f"parameters are {list(PARAMETER_NAMES)}"
        )
    if params is None:
        params = EMAParameters()
    elif not isinstance(params, EMAParameters):
        raise ValueError(f"params must be an EMAParameters, got {type(params).__name__}")
    if overrides:
        params = params.replace(**overrides)
    return EMAModel(params, dt=dt, thermal_model=thermal_model, A2c=A2c)


def build_initial_state(
    task: str, initial_state: str | None, init_kwargs: dict[str, Any] | None, failure_temperature: float
) -> tuple[str, dict[str, float]]:
    """``(initial_state, init_kwargs)`` validated, defaults filled in (``rest`` for ``track``,
    ``random`` for ``regulate``; :data:`INIT_DEFAULTS`)."""
    if initial_state is None:
        initial_state = "rest" if task == "track" else "random"
    choice("initial_state", initial_state, INITIAL_STATES)
    init = dict(INIT_DEFAULTS)
    for key, value in mapping("init_kwargs", init_kwargs, INIT_DEFAULTS).items():
        init[key] = non_negative_real(f"init_kwargs[{key!r}]", value)
    if init["d"] > failure_temperature:
        raise ValueError(
            f"init_kwargs['d'] ({init['d']}) must not exceed failure_temperature ({failure_temperature})"
        )
    return initial_state, init


def build_reference(
    task: str, reference: Any, reference_kwargs: dict[str, Any] | None, episode_steps: int, dt: float
) -> tuple[str | None, dict[str, float], np.ndarray | None]:
    """``(name, kwargs, array)`` of the reference: a named generator (``array`` None), a user
    array (``name`` None) or, for ``task="regulate"``, neither (the reference is zero)."""
    if task == "regulate":
        if reference is not None:
            raise ValueError("reference is not used with task='regulate' (the reference is zero); leave it None")
        if reference_kwargs:
            raise ValueError("reference_kwargs is not used with task='regulate'; leave it None")
        return None, {}, None
    if reference is None or isinstance(reference, str):
        name = "random_steps" if reference is None else reference
        if name not in REFERENCE_NAMES:
            raise ValueError(f"reference must be one of {REFERENCE_NAMES} or an array, got {reference!r}")
        return name, check_reference_kwargs(name, reference_kwargs, dt), None
    if reference_kwargs:
        raise ValueError("reference_kwargs applies to a named reference, not to an array")
    arr = reference_samples("reference array", reference, episode_steps + 1,
                            f"one of {REFERENCE_NAMES} or an array of numbers")
    arr.setflags(write=False)
    return None, {}, arr


OBSERVATIONS = ("state", "output")


def build_measurement(observation: str, sensors: Any, sensor_noise: Any, process_noise: Any, temperature_noise: Any,
                      ) -> tuple[str, tuple[str, ...], np.ndarray | None, float, float]:
    """``(observation, sensors, sensor_std, process_std, temperature_std)`` validated:
    ``observation="output"`` measures ``sensors`` (default ``i_m, θ_l, d``) with Gaussian noise of
    standard deviations ``sensor_noise`` (a mapping sensor → σ, a sequence, or None for the
    defaults of :data:`ema_env.sensors.DEFAULT_SENSOR_STD`; 0 is an exact measurement);
    ``process_noise`` (σ_w, rad) disturbs the plant input and ``temperature_noise`` (σ_d, K)
    the winding temperature, per sample (default 0)."""
    choice("observation", observation, OBSERVATIONS)
    if observation == "state":
        if sensors is not None or sensor_noise is not None:
            raise ValueError("sensors and sensor_noise apply to observation='output' (the agent sees y); "
                             "observation='state' shows the whole state")
        names: tuple[str, ...] = ()
        std = None
    else:
        names = check_sensors(DEFAULT_SENSORS if sensors is None else sensors)
        std = np.array(sensor_std(names, sensor_noise, allow_zero=True, name="sensor_noise"))
        std.setflags(write=False)
    return (observation, names, std, non_negative_real("process_noise", process_noise),
            non_negative_real("temperature_noise", temperature_noise))


def check_noise_range(measurement: tuple[str, tuple[str, ...], np.ndarray | None, float, float], action_limit: float,
                      failure_temperature: float, envelope: np.ndarray) -> None:
    """Noise no larger than the range of what it disturbs: ``process_noise ≤ action_limit`` (the
    input's own range, rad), ``temperature_noise ≤ failure_temperature`` (K) and each sensor's σ at
    most the operating envelope of its component. Beyond these the noise is all an episode shows
    (and at 1e300 the states, the RMSE and the cost overflow to inf).

    Raises:
        ValueError: naming the argument and its accepted range.
    """
    _, sensors, std, process_std, temperature_std = measurement
    if process_std > action_limit:
        raise ValueError(f"process_noise must be in [0, action_limit = {action_limit:g}] rad, got {process_std!r}")
    if temperature_std > failure_temperature:
        raise ValueError(f"temperature_noise must be in [0, failure_temperature = {failure_temperature:g}] K, "
                         f"got {temperature_std!r}")
    for name, sigma in zip(sensors, () if std is None else std):
        bound = float(envelope[SENSOR_NAMES.index(name)])
        if sigma > bound:
            raise ValueError(f"sensor_noise[{name!r}] must be in [0, {bound:.6g}] (the operating envelope of "
                             f"{name}), got {float(sigma)!r}")


#: Bound of the ``log10 Q1`` observation entry with ``q1_range`` (the same for every range, so an
#: agent conditioned on ``Q1`` runs at any ``Q1`` inside it, e.g. a range of a single value).
LOG10_Q1_BOUND = 30.0


def build_q1_range(q1_range: Any) -> tuple[float, float] | None:
    """``(low, high)`` of the per-episode ``Q1`` (``1e-30 ≤ low ≤ high ≤ 1e12``, the bound of every
    weight: :data:`ema_env.validate.MAX_WEIGHT`), or None."""
    if q1_range is None:
        return None
    if isinstance(q1_range, (str, bytes)) or not hasattr(q1_range, "__len__") or len(q1_range) != 2:
        raise ValueError(f"q1_range must be a pair (low, high) of positive numbers, got {q1_range!r}")
    low = positive_real("q1_range[0]", q1_range[0])
    high = positive_real("q1_range[1]", q1_range[1])
    if low > high:
        raise ValueError(f"q1_range must have low <= high, got {q1_range!r}")
    if not (10.0**-LOG10_Q1_BOUND <= low and high <= MAX_WEIGHT):
        raise ValueError(f"q1_range must lie within [1e-30, {MAX_WEIGHT:g}], got {q1_range!r}")
    return low, high


def _observation_dtype(value: Any) -> type:
    try:
        obs_dtype = np.dtype(value).type
    except TypeError:
        obs_dtype = None
    if obs_dtype not in (np.float32, np.float64):
        raise ValueError(f"observation_dtype must be float32 or float64, got {value!r}")
    return obs_dtype


def episode_bytes(episode_steps: int, preview_steps: int, noise_per_step: int = 0) -> int:
    """Bytes one episode needs for its reference (generated and kept: twice ``N + 1 + H``
    float64 samples), its observation buffers and ``noise_per_step`` pre-drawn noise samples per
    step."""
    return 16 * (episode_steps + 1 + preview_steps) + 48 * (7 + preview_steps) + 8 * noise_per_step * (episode_steps + 1)


def make_config(
    task: str = "track",
    Q: Any = None,
    R: Any = 1.0,
    Q1: Any = 1e8,
    S_N: Any = None,
    P_N: Any = None,
    Q_life: Any = 0.0,
    life_halving: Any = DEFAULT_HALVING,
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
    observation: str = "state",
    sensors: Any = None,
    sensor_noise: Any = None,
    process_noise: Any = 0.0,
    temperature_noise: Any = 0.0,
    q1_range: Any = None,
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
        task=task, Q=Q, R=R, Q1=Q1, S_N=S_N, P_N=P_N, Q_life=Q_life, life_halving=life_halving, reference=reference,
        reference_kwargs=reference_kwargs, episode_steps=episode_steps,
        thermal_model=thermal_model, dt=dt, action_limit=action_limit,
        terminal_cost=terminal_cost, preview_steps=preview_steps,
        failure_temperature=failure_temperature, initial_state=initial_state,
        init_kwargs=init_kwargs, observation_dtype=observation_dtype, observation=observation, sensors=sensors,
        sensor_noise=sensor_noise, process_noise=process_noise, temperature_noise=temperature_noise,
        q1_range=q1_range, **param_overrides,
    )
    if render_mode is not None:
        raise ValueError(f"render_mode must be None (EMADegradation-v0 does not render), got {render_mode!r}")
    weights = make_weights(task, Q=4000.0 if Q is None else Q, R=R, Q1=Q1, S_N=S_N, P_N=P_N, Q_life=Q_life,
                           life_halving=life_halving)
    model = build_model(params, param_overrides, dt, thermal_model, A2c)
    episode_steps = integer("episode_steps", episode_steps, minimum=1)
    preview_steps = integer("preview_steps", preview_steps, minimum=0)
    measurement = build_measurement(observation, sensors, sensor_noise, process_noise, temperature_noise)
    noise = (len(measurement[1]) if measurement[0] == "output" else 0) + (2 if measurement[3] or measurement[4] else 0)
    memory("preview_steps" if preview_steps > episode_steps else "episode_steps",
           preview_steps if preview_steps > episode_steps else episode_steps,
           episode_bytes(episode_steps, preview_steps, noise), "one episode's reference, observations and noise")
    action_limit = positive_real("action_limit", action_limit)
    failure_temperature = positive_real("failure_temperature", failure_temperature)
    if weights.Q_life > 0.0 and failure_temperature / weights.life_halving > MAX_AGEING_EXPONENT:
        raise ValueError(
            f"failure_temperature={failure_temperature:g} K is more than {MAX_AGEING_EXPONENT:g} halvings "
            f"(life_halving={weights.life_halving:g} K) above ambient: with Q_life > 0 the ageing of a winding "
            f"that hot, 2^(d/h), would not be a number; lower failure_temperature or raise life_halving"
        )
    terminal_cost = boolean("terminal_cost", terminal_cost)
    obs_dtype = _observation_dtype(observation_dtype)
    initial_state, init = build_initial_state(weights.task, initial_state, init_kwargs, failure_temperature)
    envelope = operating_envelope(model, action_limit, init, failure_temperature)
    check_noise_range(measurement, action_limit, failure_temperature, envelope)
    obs_high = observation_bounds(model, envelope, action_limit, preview_steps)
    ref_name, ref_kwargs, ref_array = build_reference(weights.task, reference, reference_kwargs, episode_steps,
                                                      model.dt)
    cfg = EnvConfig(
        task=weights.task, model=model, weights=weights, episode_steps=episode_steps,
        preview_steps=preview_steps, reference_name=ref_name, reference_kwargs=ref_kwargs,
        reference_array=ref_array, action_limit=action_limit, terminal_cost=terminal_cost,
        failure_temperature=failure_temperature, initial_state=initial_state, init_kwargs=init,
        observation_dtype=obs_dtype, envelope=envelope, obs_high=obs_high, observation=measurement[0],
        sensors=measurement[1], sensor_std=measurement[2], process_std=measurement[3], temperature_std=measurement[4],
        q1_range=build_q1_range(q1_range), kwargs=given,
    )
    if ref_array is not None:
        cfg.check_reference_bounds(ref_array)
    elif ref_name is not None:
        peak = reference_peak(ref_name, ref_kwargs)
        if peak > cfg.obs_high[6]:
            raise ValueError(
                f"reference={ref_name!r} with reference_kwargs {ref_kwargs} reaches |r| = {peak:.6g} rad, "
                f"outside the load-position envelope ±{cfg.obs_high[6]:.6g} rad allowed by "
                f"action_limit={action_limit} (raise action_limit or shrink the reference)"
            )
    return cfg


def env_config(env: Any, name: str = "env") -> EnvConfig:
    """The :class:`EnvConfig` behind ``env``: an ``EnvConfig`` itself, a (wrapped) gymnasium env or
    native vector env of ``EMADegradation-v0``, or a Stable-Baselines3 ``VecEnv`` over it (any
    ``VecEnvWrapper`` chain).

    Raises:
        ValueError: ``env`` is none of these (the message names the argument ``name``).
    """
    if isinstance(env, EnvConfig):
        return env
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    if not isinstance(cfg, EnvConfig) and hasattr(env, "get_attr") and hasattr(env, "step_async"):
        try:
            cfg = env.get_attr("config", indices=[0])[0]
        except (AttributeError, TypeError):
            cfg = None
    if not isinstance(cfg, EnvConfig):
        raise ValueError(
            f"{name} must be EMADegradation-v0 (an EnvConfig, a gymnasium env, its native vector env, or a "
            f"Stable-Baselines3 VecEnv over it), got {type(env).__name__}"
        )
    return cfg
