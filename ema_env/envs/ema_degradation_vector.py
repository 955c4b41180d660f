"""Natively batched ``EMADegradation-v0``: ``gym.make_vec(..., vectorization_mode="vector_entry_point")``."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..batched import BatchedEMA, parse_batch_actions
from ..config import make_config
from ..validate import integer

__all__ = ["EMADegradationVectorEnv"]

_AUTORESET_NAMES = {
    "next_step": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}

_STEP_KEYS = (
    "utility", "tracking_cost", "input_cost", "degradation_cost", "ageing_cost", "delta_d", "ageing", "reference",
    "u", "action_clipped",
)


class EMADegradationVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`EMADegradationEnv` stepped together in one compiled call.

    Same keyword arguments as the single environment, plus ``num_envs`` and ``autoreset_mode``
    (``"next_step"``, Gymnasium's default; ``"same_step"``; or ``"disabled"``, where the caller
    resets finished sub-environments with ``reset(options={"reset_mask": mask})``).

    Seeding: ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list gives one seed
    per sub-environment), as :class:`gymnasium.vector.SyncVectorEnv` does, and each
    sub-environment then draws exactly what ``EMADegradationEnv.reset(seed=s + i)`` draws;
    autoresets continue each sub-environment's own generator, like an unseeded ``reset()``.

    Infos follow Gymnasium's vector convention: ``info[key]`` is an array over the
    sub-environments and ``info["_" + key]`` says which entries are set. Per-step keys are those
    of the single env (``state``, ``utility``, ``tracking_cost``, ``input_cost``,
    ``degradation_cost``, ``ageing_cost``, ``delta_d``, ``ageing``, ``reference``, ``u``, ``action_clipped``,
    ``step``, and
    ``terminal_cost`` with its terms and ``termination_reason`` where they apply; the latter only
    in steps where a sub-environment terminated). ``elapsed_steps`` counts each sub-environment's
    steps in its episode. In ``"same_step"`` mode
    ``final_obs`` and ``final_info`` hold the last observation and info of finished episodes.
    """

    metadata = {"render_modes": [], "render_fps": 100, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = AutoresetMode.NEXT_STEP, **kwargs: Any):
        mode = _AUTORESET_NAMES.get(autoreset_mode) if isinstance(autoreset_mode, str) else None
        if mode is None:
            try:
                mode = AutoresetMode(autoreset_mode)
            except ValueError:
                raise ValueError(
                    "autoreset_mode must be an AutoresetMode or one of "
                    f"{sorted(_AUTORESET_NAMES)}, got {autoreset_mode!r}"
                ) from None
        self.config = make_config(**kwargs)
        self._core = BatchedEMA(self.config, num_envs)
        self.num_envs = self._core.n
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.model = self.config.model
        self.weights = self.config.weights
        self.episode_steps = self.config.episode_steps
        self.render_mode = None
        self.single_observation_space = self.config.observation_space()
        self.single_action_space = self.config.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._reset_once = False

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = _expand_seeds(seed, self.num_envs)
        if isinstance(seed, int):
            super().reset(seed=seed)
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a boolean array of shape ({self.num_envs},), "
                    f"got {mask!r}"
                )
        idx = np.flatnonzero(mask)
        for i in idx:
            if seeds[i] is not None or self._core.rngs[i] is None:
                self._core.seed(int(i), seeds[i])
            self._core.reset_env(int(i), options or None)
        self._prev_done[idx] = False
        self._reset_once = True
        obs = self._core.observe()
        return obs, _masked(self._core.reset_info(idx), idx, self.num_envs)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._reset_once:
            raise RuntimeError("EMADegradationVectorEnv: call reset() before step()")
        a = parse_batch_actions(actions, self.num_envs)
        core = self._core
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and self._prev_done.any():
            idx = np.flatnonzero(self._prev_done)
            for i in idx:
                core.reset_env(int(i))
            active = ~self._prev_done
            out = core.step(a, active)
            info = _step_info(out, active)
            r_info = _masked(core.reset_info(idx), idx, self.num_envs)
            for key in ("state", "reference", "step"):
                info[key] = np.where(active[:, None] if key == "state" else active, info[key], r_info[key])
                info[f"_{key}"] = np.ones(self.num_envs, dtype=bool)
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED and core.done.any():
                bad = np.flatnonzero(core.done).tolist()
                raise RuntimeError(
                    f"sub-environment(s) {bad[:10]} finished; with autoreset_mode='disabled' reset "
                    "them with reset(options={'reset_mask': mask}) before stepping"
                )
            out = core.step(a)
            info = _step_info(out, None)
        terminated, truncated = out["terminated"], out["truncated"]
        done = terminated | truncated
        obs = core.observe()
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            idx = np.flatnonzero(done)
            final_info = {k: v for k, v in info.items()}
            info["final_obs"] = np.where(done[:, None], obs, 0)
            info["_final_obs"] = done.copy()
            info["final_info"] = final_info
            info["_final_info"] = done.copy()
            for i in idx:
                core.reset_env(int(i))
            obs[idx] = core.observe(idx)
            done = np.zeros_like(done)
        self._prev_done = done
        return obs, out["reward"], terminated, truncated, info

    def render(self) -> None:
        return None

    # ------------------------------------------------------------------ attributes
    @property
    def reference_trajectories(self) -> np.ndarray:
        """Current references ``r_0 … r_N`` of every sub-environment, shape (num_envs, N + 1)."""
        return self._core._refs_t[: self.episode_steps + 1].T.copy()

    @property
    def states(self) -> np.ndarray:
        """Current augmented states, shape (num_envs, 6), float64 copy."""
        return self._core.z.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in the current episode of each sub-environment, shape (num_envs,) int64 (a
        copy; 0 right after a reset), as ``EMADegradationEnv.elapsed_steps`` of each."""
        return self._core.k.copy()


def _expand_seeds(seed: Any, n: int) -> list[int | None]:
    """One seed (or None) per sub-environment, all validated before any is used."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (list, tuple)):
        if len(seed) != n:
            raise ValueError(f"seed must be None, an int or a list of {n} ints, got a list of {len(seed)}")
        return [None if s is None else integer(f"seed[{i}]", s, minimum=0) for i, s in enumerate(seed)]
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
        return [integer("seed", seed, minimum=0) + i for i in range(n)]
    raise ValueError(f"seed must be None, an int or a list of {n} ints, got {seed!r}")


def _step_info(out: dict[str, np.ndarray], active: np.ndarray | None) -> dict[str, Any]:
    n = out["reward"].shape[0]
    everyone = np.ones(n, dtype=bool)
    mask = everyone if active is None else active.copy()
    info: dict[str, Any] = {"state": out["state"], "step": out["step"]}
    info["_state"] = everyone
    info["_step"] = everyone
    for key in _STEP_KEYS:
        info[key] = out[key]
        info[f"_{key}"] = mask
    if out["terminal_cost"] is not None:
        ended = out["truncated"] & ~out["terminated"]
        for key in ("terminal_cost", "terminal_tracking_cost", "terminal_degradation_cost"):
            info[key] = out[key]
            info[f"_{key}"] = ended
    if out["termination_reason"] is not None:
        info["termination_reason"] = out["termination_reason"]
        info["_termination_reason"] = out["terminated"].copy()
    return info


def _masked(values: dict[str, np.ndarray], idx: np.ndarray, n: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, v in values.items():
        full = np.zeros((n,) + v.shape[1:], dtype=v.dtype)
        full[idx] = v
        out[key] = full
        m = np.zeros(n, dtype=bool)
        m[idx] = True
        out[f"_{key}"] = m
    return out
