"""From an observation to what a model-based policy acts on, and from its command to the action.

Shared by :class:`controllers.LQTPolicy` and :class:`controllers.MPCPolicy` (one copy of each
step):

- :meth:`ObservationReader.read`: checks the shape (``(obs_dim,)`` or ``(n_envs, obs_dim)``),
  undoes an SB3 ``VecNormalize`` and returns float64 rows;
- :meth:`ObservationReader.estimate`: with ``estimator="kalman"`` (an env with
  ``observation="output"``), replaces the measured outputs ``y_k`` (the first ``p`` entries) by
  the Kalman estimate ``ẑ_{k|k}`` of :func:`controllers.estimation.kalman_filter_for` (one filter
  per sub-environment, reset at episode starts): certainty equivalence, the separation principle's
  LQG; without an estimator the rows are returned as they are (the state comes first);
- :meth:`ObservationReader.act`: the normalised action ``u / action_limit`` clipped to ``[-1, 1]``
  (counted), then the filters' time update with the input the env applies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ema_env.config import EnvConfig

from .env_access import observation_normalizer
from .estimation import initial_state_prior, kalman_filter_for

__all__ = ["ObservationReader", "ClipCounts"]

ESTIMATORS = (None, "kalman")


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
        self.filters: list[Any] = []
        if estimator is not None:
            self.prior_mean, _ = initial_state_prior(config)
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
        p = len(self.config.sensors)
        if len(self.filters) != n:
            self.filters = [kalman_filter_for(self.config, *self.kalman) for _ in range(n)]
            starts = np.ones(n, dtype=bool)
        for i in np.flatnonzero(starts):
            self.filters[i].reset(self.prior_mean, n_rows=1)
        zhat = np.stack([f.update(rows[i, :p]) for i, f in enumerate(self.filters)])
        return np.concatenate([zhat, rows[:, p:]], axis=1)

    def act(self, u: np.ndarray, batched: bool) -> np.ndarray:
        """Normalised float32 action(s) ``clip(u / action_limit, −1, 1)`` of shape ``(n, 1)``
        (``(1,)`` if not ``batched``), clips counted; the filters' time update with that input."""
        a = np.asarray(u, dtype=np.float64).reshape(-1) / self.action_limit
        self.n_predictions += a.size
        self.n_clipped += int((np.abs(a) > 1.0).sum())
        a = np.clip(a, -1.0, 1.0).astype(np.float32)[:, None]
        if self.estimator is not None:
            for i, f in enumerate(self.filters):
                f.predict(float(a[i, 0]) * self.action_limit)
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
