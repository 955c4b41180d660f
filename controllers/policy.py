"""``LQTPolicy``: the analytic controllers as Stable-Baselines3-style policies.

``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)`` has SB3's
signature, so ``stable_baselines3.common.evaluation.evaluate_policy(LQTPolicy(env), env)`` runs it
like a trained agent. The policy is built from an :class:`ema_env.config.EnvConfig` (the one
description of a task) or from an environment that holds one (a ``gym.Env``, the native vector env
or any SB3 ``VecEnv`` over ``EMADegradation-v0``). At each episode start it designs the controller
for the episode's reference — read from the environment, or given to :meth:`LQTPolicy.reset` when
the policy was built from a configuration — and from then on acts on the observation alone by the
affine law of :mod:`controllers.law`, ``u_k = −K_k z_k + f_k`` with ``z_k = obs[:6]`` (the causal
LQT uses the observed reference window instead of ``f_k``). Built from an env, it also reads the
env's step counter, so a reset without ``episode_start`` is not missed (:meth:`LQTPolicy.predict`). It returns the normalised action
``u / action_limit`` clipped to ``[-1, 1]``; ``clip_fraction`` says how often it had to clip.

Methods (``task="regulate"`` gives the corresponding LQR):

==============  ==============================================================================
``exact``       the true optimum on the simulated model (:mod:`controllers.exact`)
``paper``       the paper's recursions as printed (:mod:`controllers.paper`)
``causal``      infinite-horizon tracker with a reference generator (:mod:`controllers.causal`)
``classical``   the LQT of the plant alone (Q1 = 0, no d): degradation-blind baseline
==============  ==============================================================================

``horizon="finite"`` (default; time-varying gains over the episode) or ``"infinite"``
(steady-state gains); ``causal`` is infinite-horizon only.

Partial measurement. On an env with ``observation="output"`` (it shows ``y = C z + v``, not the
state) the policy needs ``estimator="kalman"``: the LQG of the separation principle, the same
gains on the Kalman estimate ``ẑ_{k|k}`` of :func:`controllers.estimation.kalman_filter_for` (the
env's sensors, noise and initial-state distribution), ``u_k = −K_k ẑ_{k|k} + f_k``. One filter
per sub-environment (they may reset at different times).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ema_env.config import EnvConfig, env_config

from .causal import DEFAULT_GAMMA, causal_gain
from .dare import solve_dare
from .env_access import episode_reference, is_sb3_vec_env
from .exact import classical_design, lq_design, riccati_gains, steady_state_lq_design
from .law import FeedbackLaw, LQDesign
from .observation import ClipCounts, ObservationReader
from .paper import paper_design, paper_steady_state_design
from .problem import augmented_lq

__all__ = ["LQTPolicy", "METHODS", "HORIZONS", "check_observation", "check_episode_start", "step_counter",
           "env_steps", "resync_starts", "start_steps"]

METHODS = ("exact", "paper", "causal", "classical")
HORIZONS = ("finite", "infinite")


# ---------------------------------------------------------------------- inputs of predict()
def check_observation(rows: np.ndarray) -> None:
    """Raise ``ValueError`` unless every entry of the observation rows (n, obs_dim) is finite."""
    if not np.isfinite(rows).all():
        bad = np.flatnonzero(~np.isfinite(rows).all(axis=1)).tolist()
        raise ValueError(f"observation has non-finite entries (NaN or inf) at rows {bad[:10]}"
                         + (f" and {len(bad) - 10} more" if len(bad) > 10 else "")
                         + ": a policy acts on finite observations only")


def check_episode_start(episode_start: Any, n: int, batched: bool) -> np.ndarray | None:
    """``episode_start`` as a boolean array (n,), or None if it is None.

    Accepted: booleans (or 0/1 integers) of shape ``(n,)``, one per observation row; for a single
    (unbatched) observation also a scalar.

    Raises:
        ValueError: naming ``episode_start``, the shape it must have and what it got.
    """
    if episode_start is None:
        return None
    a = np.asarray(episode_start)
    shape_ok = a.shape == (n,) or (not batched and a.shape == ())
    values_ok = a.dtype == np.bool_ or (a.dtype.kind in "iu" and bool(np.isin(a, (0, 1)).all()))
    if not (shape_ok and values_ok):
        raise ValueError(
            f"episode_start must be booleans of shape ({n},), one per observation row"
            + ("" if batched else " (or a single boolean)")
            + f", got {a.dtype.name} of shape {a.shape}"
        )
    return a.astype(bool).reshape(n)


def step_counter(env: Any) -> Callable[[], np.ndarray] | None:
    """A function giving the steps taken in the current episode of each sub-environment of
    ``env`` (a gymnasium env, the native vector env or an SB3 ``VecEnv`` over
    ``EMADegradation-v0``) as an int array, or None if ``env`` cannot tell (no env, another env)."""
    if env is None or isinstance(env, EnvConfig):
        return None
    base = getattr(env, "unwrapped", None)  # (of an SB3 VecEnv too: the innermost VecEnv)
    if isinstance(getattr(base, "elapsed_steps", None), np.ndarray):  # native vector env, make_sb3_vec_env
        return lambda: base.elapsed_steps
    if is_sb3_vec_env(env):  # e.g. a DummyVecEnv of gymnasium envs
        try:
            env.get_attr("elapsed_steps")
        except (AttributeError, TypeError, ValueError):
            return None
        return lambda: np.asarray(env.get_attr("elapsed_steps"), dtype=np.int64)
    if hasattr(type(base), "elapsed_steps"):  # one env
        return lambda: np.array([base.elapsed_steps], dtype=np.int64)
    return None


def env_steps(counter: Callable[[], np.ndarray] | None, n: int) -> np.ndarray | None:
    """The steps of :func:`step_counter` ``counter`` if it gives one per row of ``n``, else None."""
    if counter is None:
        return None
    steps = counter()
    return steps if steps.shape == (n,) else None


def resync_starts(k: np.ndarray, starts: np.ndarray, env_k: np.ndarray | None) -> np.ndarray:
    """The rows to start: ``starts`` and the rows whose env has just been reset (its step count is
    0) while the policy, not told (no ``episode_start``), is at a later step.

    Raises:
        RuntimeError: a row whose env is at another step than the policy, not 0: the policy has
            not seen every step of the episode.
    """
    if env_k is None or env_k.tolist() == k.tolist():  # (lists: the fast test for a few rows)
        return starts
    missed = ~starts & (env_k != k)
    if not missed.any():
        return starts
    lost = np.flatnonzero(missed & (env_k != 0))
    if lost.size:
        i = int(lost[0])
        raise RuntimeError(
            f"sub-environment {i} is at step {int(env_k[i])} of its episode but the policy has acted "
            f"{int(k[i])} times in it: call predict once per env step, or pass episode_start=True for "
            "the rows to restart (the policy then reads the episode's reference and step from the env)"
        )
    return starts | missed


def start_steps(env_k: np.ndarray | None, rows: np.ndarray, N: int) -> np.ndarray:
    """The step at which started ``rows`` continue: the env's step (0 after a reset; a policy
    started mid-episode takes it up where the env is) where known and before the end, else 0."""
    if env_k is None:
        return np.zeros(rows.size, dtype=np.int64)
    k = env_k[rows]
    return np.where(k < N, k, 0)


class LQTPolicy(ClipCounts):
    """An analytic LQT/LQR as an SB3-style policy on ``EMADegradation-v0`` (module docstring).

    Args:
        env: an :class:`EnvConfig`, or the environment the policy will act on (its configuration
            is read once; its references at each episode start).
        method: ``"exact"`` | ``"paper"`` | ``"causal"`` | ``"classical"``.
        horizon: ``"finite"`` | ``"infinite"`` (``"causal"``: infinite only).
        gamma: discount of the causal LQT (default :data:`controllers.causal.DEFAULT_GAMMA`).
        F: reference generator of the causal LQT acting on the observed window
            ``[r_k … r_{k+H}]`` ((H+1) × (H+1); default: shift and hold the last sample).
        estimator: ``None`` (the env shows the state) or ``"kalman"`` (it shows ``y``: module
            docstring).
        kalman: the filter's ``kind``, ``"time_varying"`` (default) or ``"steady"``.
        kalman_structure: ``"auto"`` (default), ``"augmented"`` (6 states) or ``"plant"`` (5 states,
            ``d`` propagated): :class:`controllers.estimation.KalmanFilter`.

    Raises:
        ValueError: unknown ``method``/``horizon``, a combination that does not exist, or an
            ``env`` that is not ``EMADegradation-v0``.
        controllers.DAREError: an infinite-horizon design whose Riccati equation has no accurate
            stabilising solution for this configuration.
    """

    def __init__(
        self, env: Any, method: str = "exact", horizon: str | None = None, gamma: float | None = None,
        F: Any = None, estimator: str | None = None, kalman: str = "time_varying", kalman_structure: str = "auto",
    ):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if horizon is None:
            horizon = "infinite" if method == "causal" else "finite"
        if horizon not in HORIZONS:
            raise ValueError(f"horizon must be one of {HORIZONS}, got {horizon!r}")
        if method == "causal" and horizon != "infinite":
            raise ValueError("method='causal' is an infinite-horizon controller: use horizon='infinite'")
        if (gamma is not None or F is not None) and method != "causal":
            raise ValueError("gamma and F apply to method='causal' only")
        self.method = method
        self.horizon = horizon
        self.gamma = DEFAULT_GAMMA if gamma is None else float(gamma)
        cfg = env_config(env)
        self.reader = ObservationReader(cfg, env, estimator, kalman, kalman_structure, lqg_hint=" (the LQG)")
        self.estimator = estimator
        self.config = cfg
        self._env = None if isinstance(env, EnvConfig) else env
        self._steps = step_counter(self._env)  # the env's step counter: resets it was not told of
        self.model = cfg.model
        self.weights = cfg.weights
        self.action_limit = cfg.action_limit
        self.observation_space = cfg.observation_space()
        self.action_space = cfg.action_space()
        self._window = cfg.preview_steps + 1
        self._lq = augmented_lq(self.model, self.weights)
        self._gains_cache: dict[int, tuple] = {}
        self._law: FeedbackLaw | None = None
        self._k = np.zeros(0, dtype=np.int64)
        self._causal: tuple[np.ndarray, np.ndarray] | None = None
        if method == "causal":
            if F is not None:
                F = np.asarray(F, dtype=np.float64)
                if F.shape != (self._window, self._window):
                    raise ValueError(
                        f"F must be {self._window}x{self._window} (the observed reference window r_k … "
                        f"r_(k+H), H = preview_steps = {cfg.preview_steps}), got shape {F.shape}"
                    )
            self._causal = causal_gain(self.model, self.weights, F=F, gamma=self.gamma, window=self._window)
        self._dare = None
        if method == "exact" and horizon == "infinite":  # solved (and checked) once, here
            self._dare = solve_dare(self._lq.A, self._lq.B, self._lq.Qz, self._lq.Ru, self._lq.Nzu)

    # ------------------------------------------------------------------ design
    def design(self, reference: np.ndarray) -> LQDesign | tuple[np.ndarray, np.ndarray]:
        """The controller for one episode with references ``r_0 … r_N``: an :class:`LQDesign`, or
        for ``causal`` its constant gains ``(K_z, K_w)`` (which do not depend on the reference)."""
        if self._causal is not None:
            return self._causal
        r = np.asarray(reference, dtype=np.float64).reshape(-1)
        if self.weights.task == "regulate":
            r = np.zeros_like(r)
        if self.method == "exact":
            if self.horizon == "infinite":
                return steady_state_lq_design(self._lq, r, meta={"method": "exact", "horizon": "infinite"},
                                              solution=self._dare)
            N = r.size - 1
            if N not in self._gains_cache:
                self._gains_cache = {N: riccati_gains(self._lq, N)}
            return lq_design(self._lq, r, gains=self._gains_cache[N], meta={"method": "exact", "horizon": "finite"})
        if self.method == "paper":
            if self.horizon == "infinite":
                return paper_steady_state_design(self.model, self.weights, r)
            return paper_design(self.model, self.weights, r)
        return classical_design(self.model, self.weights, r, horizon=self.horizon)

    def law(self, references: Sequence[np.ndarray]) -> FeedbackLaw:
        """The stacked law of episodes with references ``references[i]`` (each ``r_0 … r_N``)."""
        N = self.config.episode_steps
        return FeedbackLaw.from_designs([self.design(r) for r in references], N=N, window=self._window)

    def reset(self, references: Sequence[np.ndarray]) -> None:
        """Start episodes in ``len(references)`` sub-environments with these references (for a
        policy built from an :class:`EnvConfig`; with an env, :meth:`predict` reads them itself)."""
        self._law = self.law(references)
        self._k = np.zeros(len(references), dtype=np.int64)

    # ------------------------------------------------------------------ SB3 API
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Normalised action(s) for observation(s) of shape (obs_dim,) or (n_envs, obs_dim).

        ``episode_start`` (n_envs,) booleans mark sub-environments whose episode starts with this
        observation (SB3 passes the previous step's dones); the first call counts as a start. At a
        start the controller is designed for the episode's reference, read from the env.

        A policy built from an env also reads the env's step counter at each call: a
        sub-environment reset without ``episode_start`` (e.g. ``env.reset(seed=...)`` between
        episodes) is started all the same, on its new reference, so the action is the one a
        fresh policy would give; a sub-environment at another step than the calls the policy has
        seen (a step taken without ``predict``, a repeated call) is refused. A policy started
        on an episode under way takes it up at the env's step. A policy built from an
        :class:`EnvConfig` cannot see the env: call :meth:`reset` at episode starts. The analytic
        policies are deterministic; ``deterministic`` is accepted and ignored.

        Raises:
            ValueError: an observation of the wrong shape or with NaN/inf entries; an
                ``episode_start`` that is not (n_envs,) booleans.
            RuntimeError: a sub-environment at another step than the policy (above), or past the
                episode's end without ``episode_start``; a policy built from an
                :class:`EnvConfig` at an episode start without :meth:`reset`.
        """
        obs2, batched = self.reader.read(observation)
        check_observation(obs2)
        n = obs2.shape[0]
        given = check_episode_start(episode_start, n, batched)
        fresh = self._law is None or self._k.size != n
        if fresh:
            starts = np.ones(n, dtype=bool)
        else:
            starts = np.zeros(n, dtype=bool) if given is None else given
        env_k = env_steps(self._steps, n)
        if not fresh:
            starts = resync_starts(self._k, starts, env_k)
        if starts.any():
            if self._env is None:
                raise RuntimeError(
                    "this LQTPolicy was built from an EnvConfig: call reset(references) at episode starts"
                )
            rows = np.flatnonzero(starts)
            if fresh:
                self._law = self.law([episode_reference(self._env, i) for i in range(n)])
                self._k = np.zeros(n, dtype=np.int64)
            else:
                for i in rows:
                    self._law.set_row(int(i), self.design(episode_reference(self._env, int(i))))
            self._k[rows] = start_steps(env_k, rows, self._law.N)
        if self._k.max() >= self._law.N:
            i = int(np.argmax(self._k))
            raise RuntimeError(
                f"sub-environment {i} is at step {int(self._k[i])} but its design covers N = {self._law.N} "
                "steps; pass episode_start at resets"
            )
        obs2 = self.reader.estimate(obs2, starts)  # the LQG: the law on [ẑ_{k|k}, reference window]
        u = self._law.control(self._k, obs2)
        self._k += 1
        return self.reader.act(u, batched), None

    @property
    def causal_gains(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(K_z, K_w)`` of the causal LQT (``u = −K_z z − K_w w``), ``None`` for other methods."""
        return self._causal

    def __repr__(self) -> str:
        return f"LQTPolicy(method={self.method!r}, horizon={self.horizon!r})"
