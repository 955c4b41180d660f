"""From an observation to what a model-based policy acts on, and from its command to the action.

:class:`KalmanLoop` is the certainty-equivalent loop, written once: on a batch of rows
``[y_k, rest]`` that start together, the measurement update on ``y_k`` gives the rows
``[ẑ_{k|k}, rest]`` (``rest``: e.g. the reference window), the caller's feedback acts on them,
and the time update takes the input the env applies, ``clip(a, −1, 1) · action_limit``. The
LQG (:class:`controllers.LQGController`), the policies' :class:`ObservationReader` and the
evaluation's batched rows (:mod:`train.evaluation.policies`) act through it.

:class:`ObservationReader` is shared by :class:`controllers.LQTPolicy` and
:class:`controllers.MPCPolicy` (one copy of each step):

- :meth:`ObservationReader.read`: checks the shape (``(obs_dim,)`` or ``(n_envs, obs_dim)``),
  undoes an SB3 ``VecNormalize`` and returns float64 rows;
- :meth:`ObservationReader.estimate`: with ``estimator="kalman"`` (an env with
  ``observation="output"``), replaces the measured outputs ``y_k`` (the first ``p`` entries) by
  the Kalman estimate ``ẑ_{k|k}`` of :func:`controllers.estimation.kalman_filter_for` (one
  :class:`KalmanLoop` per sub-environment, restarted at its episode starts): certainty equivalence, the separation principle's
  LQG; without an estimator the rows are returned as they are (the state comes first);
- :meth:`ObservationReader.act`: the normalised action ``u / action_limit`` clipped to ``[-1, 1]``
  (counted), then the filters' time update with the input the env applies.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ema_env.config import EnvConfig

from .env_access import observation_normalizer
from .estimation import Estimator, initial_state_prior, kalman_filter_for

__all__ = ["KalmanLoop", "ObservationReader", "ClipCounts"]

ESTIMATORS = (None, "kalman")


class KalmanLoop:
    """The certainty-equivalent loop (module docstring) on a batch of rows that start together.

    Per sample ``k``: :meth:`measure` (``[y_k, rest]`` → ``[ẑ_{k|k}, rest]``), the caller's
    feedback on those rows, then :meth:`applied` with the normalised action it chose (the time
    update with ``clip(a, −1, 1) · action_limit``) or :meth:`time_update` with an input in the
    plant's units; :meth:`act` does the three.

    Args:
        estimator: one filter for all rows (e.g. :class:`controllers.estimation.KalmanFilter`:
            the rows share its covariance recursion and sample index).
        p: how many entries at the head of each row are the measurements ``y_k``; ``None``: the
            rows are ``y_k`` alone and :meth:`measure` returns ``ẑ_{k|k}`` (1-D for a 1-D ``y``).
        action_limit: the input of a normalised action 1 (:meth:`applied`).
        prior_mean: ``ẑ_{0|−1}`` of :meth:`start` when none is given (None: the estimator's default, zero).
        record: keep ``ẑ_{k|k}`` of every step since :meth:`start` (:meth:`estimates`).

    Raises:
        ValueError: an estimator without ``reset``, ``update`` and ``predict``.
    """

    def __init__(self, estimator: Estimator, p: int | None = None, action_limit: float = 1.0,
                 prior_mean: Any = None, record: bool = False) -> None:
        if not all(callable(getattr(type(estimator), a, None)) for a in ("reset", "update", "predict")):
            raise ValueError(f"estimator must provide reset/update/predict, got {type(estimator).__name__}")
        self.estimator = estimator
        self.p = p
        self.action_limit = float(action_limit)
        self.prior_mean = prior_mean
        self.record = record
        self.history: list[np.ndarray] = []

    @classmethod
    def for_config(cls, config: EnvConfig, kind: str = "time_varying", structure: str = "auto",
                   record: bool = False) -> KalmanLoop:
        """The loop of an env that shows ``y`` (``observation="output"``): its filter
        (:func:`controllers.estimation.kalman_filter_for`), the mean of its initial state as the
        prior, its sensors' count as ``p`` and its ``action_limit``.

        Raises:
            ValueError: the config does not observe an output; NotDetectableError: a steady
                filter the sensors cannot support.
        """
        mean, _ = initial_state_prior(config)
        return cls(kalman_filter_for(config, kind, structure), p=len(config.sensors),
                   action_limit=config.action_limit, prior_mean=mean, record=record)

    def start(self, n_rows: int | None = None, z0_mean: Any = None) -> None:
        """Start every row at ``k = 0`` from ``z0_mean`` (default: ``prior_mean``); the recorded
        estimates are cleared."""
        self.estimator.reset(self.prior_mean if z0_mean is None else z0_mean, n_rows)
        self.history = []

    def measure(self, rows: Any) -> np.ndarray:
        """The measurement update on ``y_k``: the rows with ``y_k`` replaced by ``ẑ_{k|k}``."""
        if self.p is None:
            zhat = np.asarray(self.estimator.update(rows))
        else:
            zhat = np.asarray(self.estimator.update(rows[:, : self.p]))
        if self.record:
            self.history.append(zhat.copy())
        return zhat if self.p is None else np.concatenate([zhat, rows[:, self.p :]], axis=1)

    def time_update(self, u: Any) -> None:
        """The time update with the input ``u`` the plant received (its units, as given)."""
        self.estimator.predict(u)

    def applied(self, a: Any) -> None:
        """The time update with the input the env applies for the normalised action(s) ``a``:
        ``clip(a, −1, 1) · action_limit``."""
        self.time_update(np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0) * self.action_limit)

    def act(self, rows: np.ndarray, feedback: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """One sample of the loop: ``a = feedback(measure(rows))``, then :meth:`applied` with ``a``;
        returns ``a`` (the caller's normalised action, unclipped)."""
        a = feedback(self.measure(rows))
        self.applied(a)
        return a

    def estimates(self) -> np.ndarray:
        """The recorded ``ẑ_{k|k}`` of every step so far, ``(T, n_rows, 6)``."""
        return np.stack(self.history) if self.history else np.zeros((0, self.estimator.n_rows, 6))


class ObservationReader:
    """Reads observations of an env (or of the task an :class:`EnvConfig` describes) for a
    model-based policy.

    Args:
        config: the task.
        env: the env the policy acts on (an SB3 ``VecNormalize`` in its chain is undone), or None.
        estimator: ``None`` (the env shows the state) or ``"kalman"`` (it shows noisy outputs).
        kalman, kalman_structure: the filter's kind and structure
            (:func:`controllers.estimation.kalman_filter_for`).
        lqg_hint: appended to the error for an output env without an estimator.

    Raises:
        ValueError: an unknown ``estimator``; an output env without ``estimator="kalman"`` or a
            state env with it; sensors for which the filter cannot exist
            (:class:`controllers.estimation.NotDetectableError`).
    """

    def __init__(self, config: EnvConfig, env: Any = None, estimator: str | None = None,
                 kalman: str = "time_varying", kalman_structure: str = "auto", lqg_hint: str = "") -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be None or 'kalman', got {estimator!r}")
        if config.observation == "output" and estimator is None:
            raise ValueError("the env shows y = C z + v (observation='output'), not the state: pass "
                             f"estimator='kalman'{lqg_hint}")
        if config.observation != "output" and estimator is not None:
            raise ValueError("estimator='kalman' needs an env with observation='output'; this one shows the state")
        self.config = config
        self.estimator = estimator
        self.kalman = (kalman, kalman_structure)
        self.loops: list[KalmanLoop] = []  # one per sub-environment (their episodes start apart)
        if estimator is not None:
            kalman_filter_for(config, *self.kalman)  # a filter the sensors cannot support is refused here
        self.vecnormalize = None if env is None or isinstance(env, EnvConfig) else observation_normalizer(env)
        self.obs_dim = config.obs_dim
        self.action_limit = config.action_limit
        self.n_predictions = 0
        self.n_clipped = 0

    def read(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(rows, batched)``: the raw observations as float64 ``(n, obs_dim)`` and whether the
        input had a batch axis.

        Raises:
            ValueError: a shape other than ``(obs_dim,)`` or ``(n_envs, obs_dim)``.
        """
        obs = np.asarray(observation)
        if obs.shape[-1:] != (self.obs_dim,) or obs.ndim not in (1, 2):
            raise ValueError(
                f"observation must have shape ({self.obs_dim},) or (n_envs, {self.obs_dim}), got {obs.shape}"
            )
        rows = obs.reshape(-1, self.obs_dim)
        if self.vecnormalize is not None:
            rows = self.vecnormalize.unnormalize_obs(rows)
        return rows.astype(np.float64), obs.ndim == 2

    def estimate(self, rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """The rows with the state first: unchanged without an estimator; with one, the outputs
        ``y_k`` (first ``p`` entries) replaced by ``ẑ_{k|k}`` (6 entries) given ``y_0 … y_k``.
        Filters of rows in ``starts`` (and all of them when the number of rows changes) start
        from the initial-state prior."""
        if self.estimator is None:
            return rows
        n = rows.shape[0]
        if len(self.loops) != n:
            self.loops = [KalmanLoop.for_config(self.config, *self.kalman) for _ in range(n)]
            starts = np.ones(n, dtype=bool)
        for i in np.flatnonzero(starts):
            self.loops[i].start(1)
        return np.concatenate([loop.measure(rows[i : i + 1]) for i, loop in enumerate(self.loops)])

    def act(self, u: np.ndarray, batched: bool) -> np.ndarray:
        """Normalised float32 action(s) ``clip(u / action_limit, −1, 1)`` of shape ``(n, 1)``
        (``(1,)`` if not ``batched``), clips counted; the filters' time update with that input."""
        a = np.asarray(u, dtype=np.float64).reshape(-1) / self.action_limit
        self.n_predictions += a.size
        self.n_clipped += int((np.abs(a) > 1.0).sum())
        a = np.clip(a, -1.0, 1.0).astype(np.float32)[:, None]
        for i, loop in enumerate(self.loops if self.estimator is not None else ()):
            loop.applied(a[i])
        return a if batched else a[0]

    @property
    def clip_fraction(self) -> float:
        """Fraction of the actions so far that had to be clipped to [-1, 1]."""
        return self.n_clipped / self.n_predictions if self.n_predictions else 0.0


class ClipCounts:
    """The clip statistics of a policy that acts through an :class:`ObservationReader`
    (``self.reader``): a mixin of :class:`controllers.LQTPolicy` and :class:`controllers.MPCPolicy`."""

    reader: ObservationReader

    @property
    def clip_fraction(self) -> float:
        """Fraction of predicted actions that had to be clipped to [-1, 1]."""
        return self.reader.clip_fraction

    @property
    def n_predictions(self) -> int:
        """Actions predicted so far (one per sub-environment and call)."""
        return self.reader.n_predictions

    @property
    def n_clipped(self) -> int:
        """Of those, how many had to be clipped to [-1, 1]."""
        return self.reader.n_clipped
