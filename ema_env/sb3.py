"""Stable-Baselines3 ``VecEnv`` backed by the batched ``EMADegradation-v0`` simulator.

SB3 does not take Gymnasium vector envs: it wants same-step autoreset, the last observation of a
finished episode in ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``.
:class:`EMADegradationSB3VecEnv` gives it exactly that, stepping all sub-environments as one
numpy operation (``DummyVecEnv`` would loop over Python env objects)::

    from ema_env.sb3 import make_sb3_vec_env
    venv = make_sb3_vec_env(n_envs=8, seed=0, Q1=1e8)
    model = stable_baselines3.SAC("MlpPolicy", VecNormalize(venv))
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from .batched import BatchedEMA, parse_batch_actions
from .config import make_config
from .validate import integer, is_real

__all__ = ["EMADegradationSB3VecEnv", "make_sb3_vec_env"]

#: Per-step entries copied into each SB3 info dict (with ``TimeLimit.truncated``).
INFO_KEYS = ("utility", "tracking_cost", "input_cost", "degradation_cost", "ageing_cost", "delta_d", "ageing", "u",
             "action_clipped")


class EMADegradationSB3VecEnv(VecEnv):
    """``n_envs`` episodes of ``EMADegradation-v0`` as an SB3 ``VecEnv``.

    Args:
        n_envs: number of sub-environments (>= 1).
        seed: seeds of the first ``reset``: sub-environment ``i`` gets ``seed + i`` and draws
            exactly what ``gym.make("EMADegradation-v0", **kwargs).reset(seed=seed + i)`` draws;
            later episodes continue each sub-environment's generator (SB3's convention).
        **kwargs: the keyword arguments of ``EMADegradation-v0``.

    Rewards are float64. ``get_attr`` serves ``reference_trajectory``, ``state``,
    ``elapsed_steps`` (per sub-environment) and the shared ``model``, ``weights``, ``config``,
    ``episode_steps``, ``action_limit``, ``observation_space``, ``action_space``, ``render_mode``.
    """

    def __init__(self, n_envs: int = 1, seed: int | None = None, **kwargs: Any) -> None:
        if seed is not None and not is_real(seed):  # a number is checked at the first reset
            raise ValueError(f"seed must be an integer >= 0 or None, got {seed!r}")
        self.config = make_config(**kwargs)
        self._core = BatchedEMA(self.config, n_envs)
        self.render_mode = None
        super().__init__(self._core.n, self.config.observation_space(), self.config.action_space())
        self.metadata = {"render_modes": []}
        if seed is not None:
            self.seed(seed)
        self._actions: np.ndarray | None = None
        self._reset_once = False

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            if self._seeds[i] is not None or self._core.rngs[i] is None:
                self._core.seed(i, self._seeds[i])
            self._core.reset_env(i, self._options[i] or None)
        info = self._core.reset_info(np.arange(self.num_envs))
        self.reset_infos = [{k: v[i] for k, v in info.items()} for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        self._reset_once = True
        return self._core.observe()

    def seed_rows(self, seeds: Sequence[int | None]) -> None:
        """Seeds of the next ``reset``, one per sub-environment (``seed(s)`` gives ``s + i``):
        ``seed_rows([s] * n_envs)`` makes every sub-environment start the same episode.

        Raises:
            ValueError: not ``num_envs`` seeds, or a seed that is not an integer >= 0 (or None).
        """
        seeds = list(seeds)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seeds must hold num_envs = {self.num_envs} seeds, got {len(seeds)}")
        self._seeds = [None if s is None else integer(f"seeds[{i}]", s, minimum=0) for i, s in enumerate(seeds)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if not self._reset_once:
            raise RuntimeError("EMADegradationSB3VecEnv: call reset() before step()")
        a = parse_batch_actions(self._actions, self.num_envs)
        core = self._core
        out = core.step(a)
        obs = core.observe()
        terminated, truncated = out["terminated"], out["truncated"]
        dones = terminated | truncated
        cols = [out[k] for k in INFO_KEYS]
        tl = (truncated & ~terminated).tolist()
        infos: list[dict[str, Any]] = [
            {**dict(zip(INFO_KEYS, vals)), "TimeLimit.truncated": t}
            for vals, t in zip(zip(*(c.tolist() for c in cols)), tl)
        ]
        if dones.any():
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = obs[i].copy()
                if terminated[i]:
                    infos[i]["termination_reason"] = out["termination_reason"][i]
                if out["terminal_cost"] is not None and out["terminal_cost"][i]:
                    infos[i]["terminal_cost"] = float(out["terminal_cost"][i])
                core.reset_env(int(i))
                self.reset_infos[i] = {k: v[0] for k, v in core.reset_info(np.array([i])).items()}
                obs[i] = core.observe(np.array([i]))[0]
        return obs, out["reward"], dones, infos

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in the current episode of each sub-environment, shape (n_envs,) int64 (a
        copy; 0 right after a reset), as ``EMADegradationEnv.elapsed_steps`` of each."""
        return self._core.k.copy()

    def close(self) -> None:
        return None

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    # ------------------------------------------------------------------ attributes
    _SHARED = ("model", "weights", "config", "episode_steps", "action_limit",
               "observation_space", "action_space", "render_mode", "metadata")

    def _attr(self, name: str, i: int) -> Any:
        core = self._core
        if name == "reference_trajectory":
            return core.reference(i)[: core.N + 1].reshape(-1, 1)
        if name == "state":
            return core.z[i].copy()
        if name == "elapsed_steps":
            return int(core.k[i])
        if name == "episode_steps":
            return core.N
        if name == "action_limit":
            return self.config.action_limit
        if name in ("model", "weights"):
            return getattr(core, name)
        if name in self._SHARED:
            return getattr(self, name)
        raise AttributeError(
            f"EMADegradationSB3VecEnv has no per-environment attribute {name!r}; available: "
            f"{['reference_trajectory', 'state', 'elapsed_steps', *self._SHARED]}"
        )

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [self._attr(attr_name, i) for i in self._get_indices(indices)]

    def has_attr(self, attr_name: str) -> bool:
        try:
            self._attr(attr_name, 0)
        except AttributeError:
            return False
        return True

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"EMADegradationSB3VecEnv does not set attributes ({attr_name!r}); build a new env "
            "with the keyword arguments you need"
        )

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise AttributeError(
            f"EMADegradationSB3VecEnv has no per-environment methods ({method_name!r}); "
            "use reset(), step() and get_attr()"
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)


def make_sb3_vec_env(n_envs: int = 1, seed: int | None = None, **kwargs: Any) -> EMADegradationSB3VecEnv:
    """Shorthand for :class:`EMADegradationSB3VecEnv`."""
    return EMADegradationSB3VecEnv(n_envs=n_envs, seed=seed, **kwargs)
