"""``EMADegradation-v0``: an electro-mechanical actuator whose winding heats as it works."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from ..config import EnvConfig, make_config
from ..cost import stage_utility, terminal_cost
from ..sensors import SENSOR_NAMES

__all__ = ["EMADegradationEnv"]


class EMADegradationEnv(gym.Env):
    """
    ## Description

    A position-controlled electro-mechanical actuator (EMA): a DC motor with a current loop
    drives a load through an elastic coupling (the 5th-order model of eqs. (40)-(42) of
    "Degradation tolerant optimal control design for linear discrete-time systems", Table 1
    constants). The copper losses heat the winding; its temperature above ambient ``d`` is the
    degradation state (eq. (43)): ``ḋ = R0·g(i_m) + T0·d`` with ``g(i) = i`` (``"linear"``, the
    affine model the paper designs on) or ``g(i) = |i|`` (``"abs"``, eq. (43) as printed). The
    continuous augmented system is discretised exactly by zero-order hold at ``dt = 0.01 s``
    (``env.unwrapped.model`` holds every matrix, see :class:`ema_env.EMAModel`).

    The agent sets the position reference ``u = θ_ref`` of the inner loop and must make the load
    position ``θ_l`` follow a reference ``r_k`` while spending little input energy and heating
    the winding slowly: the reward is the negated utility of the paper.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the normalised input. The applied input is
    ``u = action_limit · a`` rad. Actions outside ``[-1, 1]`` are clipped and
    ``info["action_clipped"]`` says so; a non-finite or wrongly shaped action raises
    ``ValueError``. The default ``action_limit = 50`` rad covers the optimal tracker: the exact
    LQT peaks near 10 rad on the default references at ``Q1 = 1e8`` and at 48.7 rad on the
    paper's 1-rad step with ``Q1 = 1e2``.

    ## Observation Space

    ``Box(-high, high, (7 + H,), float32)`` (``observation_dtype=np.float64`` for exact
    controllers), ``H = preview_steps``:

    | Num     | Observation                          | Unit |
    |---------|--------------------------------------|------|
    | 0       | motor current ``i_m``                | A    |
    | 1       | motor position ``θ_m``               | rad  |
    | 2       | motor speed ``ω_m``                  | rad/s|
    | 3       | load position ``θ_l``                | rad  |
    | 4       | load speed ``ω_l``                   | rad/s|
    | 5       | winding temperature above ambient ``d`` | K |
    | 6 … 6+H | reference ``r_k, r_{k+1} … r_{k+H}`` | rad  |

    The bounds are twice the operating envelope: for the plant states the envelope is twice the
    worst sampled state reachable with ``|u| ≤ action_limit`` from the random-initial-state box
    (an ℓ1 impulse-response bound, ``env.unwrapped.config.envelope``; for the defaults
    ``|i_m| ≤ 53.1 A, |θ| ≤ 102 rad, |ω| ≤ 183 rad/s``), for ``d`` it is the failure threshold;
    the reference entries are bounded by the load-position envelope.

    ``observation="output"``: the first six entries are replaced by the measured outputs
    ``y_k = C z_k + v_k`` of ``sensors`` (default ``i_m, θ_l, d``: current, load position and a
    winding-temperature sensor), ``v_k ~ N(0, diag σ²)`` with ``sensor_noise`` (default σ: 0.01 A,
    the quantisation step / √12 of a 4096-count encoder on ``θ_l``, 0.1 K; ``docs/lqg.md``), so the
    observation is ``[y_k, r_k … r_{k+H}]`` (``(p + 1 + H,)``; bounds: the measured components'
    plus 8 σ). ``info["state"]`` is the true state either way.

    ``q1_range=(low, high)``: each episode draws its ``Q1`` log-uniformly in the range and the
    observation gets a last entry ``log10 Q1`` (bounded by ±30); ``info["Q1"]`` holds it.

    ## Rewards

    ``reward = −U_k`` with (docs/model.md §2, eq. (25); ``Δd_k = d_{k+1} − d_k`` as simulated)

        U_k = (C1 x_k − r_k)ᵀ Q (C1 x_k − r_k) + u_kᵀ R u_k + Δd_kᵀ Q1 Δd_k        (task="track")
        U_k = x_kᵀ Q x_k + u_kᵀ R u_k + Δd_kᵀ Q1 Δd_k                            (task="regulate")

    With ``Q_life > 0`` the utility gains the insulation's ageing ``Q_life · Δa_k``,
    ``Δa_k = dt · (2^{d_{k+1}/h} − 1)`` (s at ambient, Montsinger's rule, ``h = life_halving``;
    :mod:`ema_env.insulation`); ``Φ_N`` has no ageing term.

    ``info`` holds ``utility`` and its terms ``tracking_cost``, ``input_cost``,
    ``degradation_cost``, ``ageing_cost`` (``Q_life · Δa_k``), with ``delta_d`` and ``ageing``
    (``Δa_k``, whatever ``Q_life``). With ``terminal_cost=True`` the last step of a
    truncated episode also subtracts ``Φ_N = (C1 x_N − r_N)ᵀ S̄_N (C1 x_N − r_N) + Δd_Nᵀ P̄_N Δd_N``
    (``info["terminal_cost"]``, with its two terms in ``info["terminal_tracking_cost"]`` and
    ``info["terminal_degradation_cost"]``), so that the return is ``−J`` of eq. (25) without the ``½``.

    ## Starting State

    ``initial_state="rest"`` (default for ``track``): ``z_0 = 0``. ``"random"`` (default for
    ``regulate``): ``θ_l ~ U(−θ, θ)``, ``ω_l ~ U(−ω, ω)``, ``θ_m = N_cl N_cm θ_l``,
    ``ω_m = N_cl N_cm ω_l``, ``i_m = 0``, ``d ~ U(0, d)`` with ``init_kwargs`` ``theta=1``,
    ``omega=1``, ``d=0``. ``reset(options={"x0": [5 numbers], "d0": number, "initial_state": …})``
    overrides them. The reference is drawn first, then the initial state, then the episode's
    noise (``observation="output"``: ``v_0 … v_N``; ``process_noise`` / ``temperature_noise``:
    ``w_0 … w_{N−1}``), then ``Q1`` (``q1_range``), all from ``self.np_random``: the same seed
    gives the same episode, to the bit, and an option's draws leave the others' unchanged.

    ## Episode End

    Truncation after ``episode_steps`` steps (the env applies its own time limit).
    Termination when the winding temperature exceeds ``failure_temperature``
    (``info["termination_reason"] = "winding_failure"``), when the state leaves the envelope
    (``"envelope"``) or becomes non-finite (``"non_finite_state"``). Stepping a finished
    episode, or before ``reset``, raises ``RuntimeError``.

    ## Arguments

    ``gym.make("EMADegradation-v0", **kwargs)``:

    - ``task``: ``"track"`` (default) or ``"regulate"``.
    - ``Q`` (4000; track: 1×1, regulate: 5×5, scalar → ``Q·I``), ``R`` (1), ``Q1`` (1e8),
      ``S_N`` (= Q), ``P_N`` (= Q1): weights, symmetric, ``R > 0``, the others ``≥ 0``.
    - ``Q_life`` (0, ≤ 1e12, 1/s): weight of the ageing ``Δa_k``; ``life_halving`` (10 K, in
      [1, 1000]): the temperature rise that halves the insulation's life.
    - ``reference``: ``"random_steps"`` (default), ``"constant"``, ``"step"``, ``"square"``,
      ``"sine"`` or an array of ≥ ``episode_steps + 1`` samples; ``reference_kwargs`` sets the
      generator's parameters (see :mod:`ema_env.references`).
    - ``episode_steps`` (3000), ``dt`` (0.01 s), ``thermal_model`` (``"linear"`` | ``"abs"``),
      ``action_limit`` (50 rad), ``terminal_cost`` (False), ``preview_steps`` (0),
      ``failure_temperature`` (100 K), ``initial_state``, ``init_kwargs``,
      ``observation_dtype`` (float32), ``params`` (an :class:`EMAParameters`), ``A2c``
      (continuous degradation → plant coupling, zero) and any Table 1 field by name
      (``R_tt=0.2``, ``T0=-1e-3``, …).
    - Measurement and noise: ``observation`` (``"state"`` (default) | ``"output"``), ``sensors``
      (names among ``i_m, theta_m, omega_m, theta_l, omega_l, d``), ``sensor_noise`` (σ per
      sensor: a mapping, a sequence, or None for the defaults; 0 measures exactly),
      ``process_noise`` (σ_w, rad, added to the plant's input; the cost keeps the commanded
      ``u``), ``temperature_noise`` (σ_d, K per sample, added to ``d``). Defaults: no noise.
    - ``q1_range`` (None): ``Q1`` drawn per episode and observed (above); ``P_N`` follows the
      drawn ``Q1`` unless given.

    ## Version History

    - v0: initial version; the options ``observation``, ``sensors``, ``sensor_noise``,
      ``process_noise``, ``temperature_noise`` and ``q1_range`` were added later with defaults
      that keep the original observation, dynamics and draws (the same seed, the same episode);
      ``Q_life`` and ``life_halving`` later still, with ``Q_life = 0`` keeping the paper's reward to
      the bit (``info["ageing"]`` and ``info["ageing_cost"]`` are new keys).
    """

    metadata = {"render_modes": [], "render_fps": 100}

    def __init__(self, **kwargs: Any) -> None:
        self.config: EnvConfig = make_config(**kwargs)
        cfg = self.config
        self.model = cfg.model
        self.weights = cfg.weights
        self.episode_steps = cfg.episode_steps
        self.action_limit = cfg.action_limit
        self.observation_space = cfg.observation_space()
        self.action_space = cfg.action_space()
        self.render_mode = None
        self.reference_trajectory: np.ndarray | None = None
        self._ref: np.ndarray | None = None
        self._z: np.ndarray | None = None
        self._k = 0
        self._done = False
        self._bounds = [float(b) for b in cfg.envelope]
        self._d_fail = float(cfg.failure_temperature)
        self._H1 = cfg.preview_steps + 1
        self._obs_dtype = cfg.observation_dtype
        self._sidx = (np.array([SENSOR_NAMES.index(name) for name in cfg.sensors])
                      if cfg.observation == "output" else None)
        self._meas: np.ndarray | None = None
        self._proc: np.ndarray | None = None
        self._proc_w: list[float] = []  # the episode's input noise as Python floats (per-step speed)
        self._proc_d: list[float] = []
        self._q1: float | None = None  # the episode's Q1 with q1_range
        self._q_life = float(cfg.weights.Q_life)
        self._obs_dim = cfg.obs_dim

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        ref = self.config.draw_reference(self.np_random)
        z0 = self.config.draw_initial_state(self.np_random, options)
        if self.config.has_noise:
            self._meas, self._proc = self.config.draw_noise(self.np_random)
            if self._proc is not None:
                self._proc_w, self._proc_d = self._proc[:, 0].tolist(), self._proc[:, 1].tolist()
        self._q1 = self.config.draw_q1(self.np_random) if self.config.q1_range is not None else None
        self._ref = ref
        traj = ref[: self.episode_steps + 1].reshape(-1, 1)
        traj.setflags(write=False)
        self.reference_trajectory = traj
        self._z = z0
        self._k = 0
        self._done = False
        info = {"state": z0.copy(), "reference": float(ref[0]), "step": 0}
        if self._q1 is not None:
            info["Q1"] = self._q1
        return self._observe(z0, 0), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._z is None:
            raise RuntimeError("EMADegradation-v0: call reset() before step()")
        if self._done:
            raise RuntimeError("EMADegradation-v0: the episode has ended; call reset() before step()")
        a = _parse_action(action)
        clipped = a < -1.0 or a > 1.0
        if clipped:
            a = -1.0 if a < -1.0 else 1.0
        u = a * self.action_limit
        k = self._k
        z = self._z
        r_k = self._ref[k]
        if self._proc is None:
            zn = self.model.step(z, u)
        else:  # the plant gets u + w_k, the winding a disturbance w_d,k (the cost keeps u)
            zn = self.model.step(z, u + self._proc_w[k])
            zn[5] += self._proc_d[k]
        U, e_cost, u_cost, d_cost, dd, age = stage_utility(self.weights, self.model, z, u, r_k, zn, Q1=self._q1)
        utility = float(U)
        k1 = k + 1
        self._k = k1
        self._z = zn

        info: dict[str, Any] = {
            "state": zn.copy(),
            "utility": utility,
            "tracking_cost": float(e_cost),
            "input_cost": float(u_cost),
            "degradation_cost": float(d_cost),
            "delta_d": float(dd),
            "ageing": float(age),
            "ageing_cost": self._q_life * float(age),
            "reference": float(r_k),
            "u": u,
            "action_clipped": clipped,
            "step": k1,
        }
        reason = _termination_reason(zn.tolist(), self._bounds, self._d_fail)
        terminated = reason is not None
        truncated = k1 >= self.episode_steps
        reward = -utility
        if terminated:
            info["termination_reason"] = reason
        elif truncated and self.config.terminal_cost:
            phi, phi_tracking, phi_degradation, _ = terminal_cost(
                self.weights, self.model, zn, self._ref[k1], P_N=self._q1 if self.config.terminal_follows_q1 else None)
            info["terminal_cost"] = float(phi)
            info["terminal_tracking_cost"] = float(phi_tracking)
            info["terminal_degradation_cost"] = float(phi_degradation)
            reward -= float(phi)
        self._done = terminated or truncated
        return self._observe(zn, k1), reward, terminated, truncated, info

    def render(self) -> None:
        return None

    # ------------------------------------------------------------------ helpers
    def _observe(self, z: np.ndarray, k: int) -> np.ndarray:
        obs = np.empty(self._obs_dim, dtype=self._obs_dtype)
        if self._sidx is None:
            p = 6
            obs[:6] = z
        else:  # observation="output": y_k = C z_k + v_k
            p = len(self._sidx)
            y = z.take(self._sidx)
            obs[:p] = y if self._meas is None else np.add(y, self._meas[k], out=y)
        obs[p : p + self._H1] = self._ref[k : k + self._H1]
        if self._q1 is not None:
            obs[-1] = np.log10(self._q1)
        return obs

    @property
    def state(self) -> np.ndarray | None:
        """Current augmented state ``z_k`` (float64 copy), ``None`` before ``reset``."""
        return None if self._z is None else self._z.copy()

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._k


def _parse_action(action: Any) -> float:
    """The scalar normalised action; raises ``ValueError`` naming what is accepted (a real number
    or a real array of shape (1,): strings, booleans, complex numbers and objects are refused)."""
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        a = float(action[0])
    else:
        arr = np.asarray(action) if not isinstance(action, (str, bytes)) else None
        if arr is None or arr.dtype.kind not in "iuf":
            raise ValueError(
                f"action must be a real number or a real array of shape (1,), got {action!r}"
            )
        if arr.shape not in ((1,), ()):
            raise ValueError(f"action must have shape (1,) (or be a scalar), got shape {arr.shape}")
        a = float(arr.reshape(()))
    if not math.isfinite(a):
        raise ValueError(f"action must be finite, got {action!r}")
    return a


def _termination_reason(z: list[float], bounds: list[float], d_fail: float) -> str | None:
    for zi, b in zip(z, bounds):
        if not -b <= zi <= b:  # also true for NaN
            if not all(math.isfinite(v) for v in z):
                return "non_finite_state"
            if z[5] > d_fail:
                return "winding_failure"
            return "envelope"
    return None
