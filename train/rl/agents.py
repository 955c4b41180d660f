"""Trained Stable-Baselines3 agents of ``EMADegradation-v0``, loaded for evaluation.

An agent folder (a run folder written by ``ema-degradation train``, its ``best/`` sub-folder, or a
shipped ``train/pretrained/<name>/``) holds ``model.zip``, ``vecnormalize.pkl`` (the frozen
observation normalisation) and ``config.yml`` (algorithm and env kwargs it was trained with)::

    from train.agents import load_agent, find_agents
    agent = load_agent("train/pretrained/sac_default", env_kwargs={"episode_steps": 3000})
    action, _ = agent.predict(raw_obs, deterministic=True)   # raw env observations

:meth:`TrainedAgent.predict` has Stable-Baselines3's signature and applies the observation
normalisation itself, so ``stable_baselines3.common.evaluation.evaluate_policy(agent, env)`` runs
it on a plain (un-normalised) env like :class:`controllers.LQTPolicy`.

An agent only fits an env whose observation and action spaces equal the ones it was trained on
(``preview_steps`` sets the observation size, ``action_limit`` the meaning of the action and the
observation bounds): :meth:`TrainedAgent.check_env` (and ``load_agent(path, env_kwargs=...)``)
raise a ``ValueError`` naming both spaces and the env kwargs that differ.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from gymnasium import spaces

from ema_env import ENV_ID
from ema_env.config import EnvConfig, make_config

__all__ = [
    "ALGOS",
    "AGENT_FILES",
    "TASK_KWARGS",
    "TrainedAgent",
    "load_agent",
    "find_agents",
    "agent_thermal_model",
    "run_episodes",
    "PRETRAINED_DIR",
]

#: Files of an agent folder.
AGENT_FILES = ("model.zip", "vecnormalize.pkl", "config.yml")
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"

#: Env kwargs that set the task or the episode distribution but neither space nor the action
#: scale: an agent may be evaluated with other values of these (see :attr:`TrainedAgent.interface_kwargs`).
TASK_KWARGS = frozenset(
    {"task", "Q", "R", "Q1", "S_N", "P_N", "reference", "reference_kwargs", "episode_steps",
     "terminal_cost", "initial_state"}
)


def _algo_classes() -> dict[str, type]:
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}


ALGOS = ("ppo", "sac", "td3")


# ---------------------------------------------------------------------- env inspection
def _env_config(env: Any) -> EnvConfig | None:
    """The :class:`EnvConfig` behind a gymnasium env / vector env or an SB3 VecEnv, if any."""
    if hasattr(env, "get_attr") and hasattr(env, "step_async"):
        try:
            cfg = env.get_attr("config", indices=[0])[0]
        except (AttributeError, TypeError):
            cfg = None
        if isinstance(cfg, EnvConfig):
            return cfg
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    return cfg if isinstance(cfg, EnvConfig) else None


def _env_spaces(env: Any) -> tuple[spaces.Space, spaces.Space]:
    """(single) observation and action spaces of ``env``."""
    if hasattr(env, "single_observation_space"):  # gymnasium vector env
        return env.single_observation_space, env.single_action_space
    return env.observation_space, env.action_space


def _obs_normalising_wrapper(env: Any) -> bool:
    """Whether ``env`` is (wrapped in) an SB3 VecNormalize that normalises observations."""
    from stable_baselines3.common.vec_env import VecNormalize

    e = env
    while e is not None:
        if isinstance(e, VecNormalize):
            return bool(e.norm_obs)
        e = getattr(e, "venv", None)
    return False


def _box_summary(space: spaces.Space) -> str:
    if isinstance(space, spaces.Box):
        return f"Box(shape={space.shape}, dtype={np.dtype(space.dtype).name})"
    return repr(space)


def _box_difference(trained: spaces.Space, env: spaces.Space) -> str | None:
    """None if the spaces agree (shape and bounds to 1e-6 relative; dtype may differ), else why."""
    if not (isinstance(trained, spaces.Box) and isinstance(env, spaces.Box)):
        return None if trained == env else f"trained {trained!r}, env {env!r}"
    if trained.shape != env.shape:
        return f"shape {trained.shape} (trained) vs {env.shape} (env)"
    lo_t, hi_t = np.asarray(trained.low, np.float64), np.asarray(trained.high, np.float64)
    lo_e, hi_e = np.asarray(env.low, np.float64), np.asarray(env.high, np.float64)
    bad = ~(np.isclose(lo_t, lo_e, rtol=1e-6, atol=0) & np.isclose(hi_t, hi_e, rtol=1e-6, atol=0))
    if not bad.any():
        return None
    idx = np.flatnonzero(bad.reshape(-1))
    parts = [
        f"[{i}] ±{hi_t.reshape(-1)[i]:.6g} (trained) vs ±{hi_e.reshape(-1)[i]:.6g} (env)" for i in idx[:4]
    ]
    more = f" and {idx.size - 4} more" if idx.size > 4 else ""
    return f"shape {trained.shape}, bounds differ at " + ", ".join(parts) + more


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    except (TypeError, ValueError):
        return repr(a) == repr(b)


def _resolved_kwargs(cfg: EnvConfig) -> dict[str, Any]:
    """Every env kwarg of ``cfg`` with its value (defaults filled in; model parameters resolved)."""
    params = cfg.model.params.as_dict()
    out = {k: v for k, v in cfg.kwargs.items() if k not in params}
    out.update(
        observation_dtype=np.dtype(cfg.observation_dtype).name,
        initial_state=cfg.initial_state,
        init_kwargs=dict(cfg.init_kwargs),
        reference_kwargs=dict(cfg.reference_kwargs),
        **{k: v for k, v in cfg.weights.as_dict().items() if k != "task"},
    )
    if cfg.reference_array is not None:
        out["reference"] = "array"
    out.update(params)
    return out


def differing_env_kwargs(trained: EnvConfig, env: EnvConfig) -> dict[str, tuple[Any, Any]]:
    """``{name: (trained value, env value)}`` for every env kwarg that differs."""
    a, b = _resolved_kwargs(trained), _resolved_kwargs(env)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if not _same(a.get(k), b.get(k))}


# ---------------------------------------------------------------------- the agent
class TrainedAgent:
    """A trained SB3 model and its frozen observation normalisation, acting on raw observations.

    Attributes:
        algo: ``"ppo"`` | ``"sac"`` | ``"td3"``.
        name: the agent's name (its folder's name, ``<run>-best`` for a run's best model).
        path: the folder it was loaded from (None for an in-memory agent).
        env_kwargs: the env kwargs it was trained with.
        config: the run's resolved configuration (``config.yml``).
        model: the Stable-Baselines3 model.
        normalizer: the frozen ``VecNormalize`` (``obs_rms``, ``clip_obs``, ``epsilon``,
            ``norm_obs``; no env attached) whose ``normalize_obs`` :meth:`predict` applies.
        observation_space, action_space: the spaces it was trained on.
    """

    def __init__(
        self,
        model: Any,
        normalizer: Any,
        config: dict[str, Any],
        name: str = "agent",
        path: Path | None = None,
    ) -> None:
        self.model = model
        self.normalizer = normalizer
        self.config = config
        self.algo: str = str(config.get("algo", type(model).__name__.lower()))
        self.env_kwargs: dict[str, Any] = dict(config.get("env_kwargs") or {})
        self.name = name
        self.path = path
        self.observation_space: spaces.Box = model.observation_space
        self.action_space: spaces.Box = model.action_space
        self._obs_dim = int(np.prod(self.observation_space.shape))
        self._trained_config: EnvConfig | None = None

    # ------------------------------------------------------------------ interface
    @property
    def trained_config(self) -> EnvConfig:
        """The :class:`EnvConfig` of the env it was trained on (built from ``env_kwargs``)."""
        if self._trained_config is None:
            self._trained_config = make_config(**self.env_kwargs)
        return self._trained_config

    @property
    def preview_steps(self) -> int:
        return self._obs_dim - 7

    @property
    def interface_kwargs(self) -> dict[str, Any]:
        """The training env kwargs an env must share to fit this agent (all but :data:`TASK_KWARGS`):
        ``gym.make(ENV_ID, **{**task_kwargs, **agent.interface_kwargs})`` builds a compatible env."""
        return {k: v for k, v in self.env_kwargs.items() if k not in TASK_KWARGS}

    def env_kwargs_for(self, **task_kwargs: Any) -> dict[str, Any]:
        """Env kwargs for evaluating this agent on the task ``task_kwargs`` (default: the default
        env): ``task_kwargs`` plus :attr:`interface_kwargs`, which take precedence only for keys
        the caller did not give."""
        return {**self.interface_kwargs, **task_kwargs}

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless ``env`` has the spaces this agent was trained on.

        ``env``: a gymnasium env (wrapped or not), a gymnasium vector env, an SB3 VecEnv, or an
        :class:`EnvConfig`. The message names both spaces and the env kwargs that differ. An env
        wrapped in a ``VecNormalize`` that normalises observations is refused too: the agent
        normalises raw observations itself.
        """
        if isinstance(env, EnvConfig):
            cfg, obs_space, act_space = env, env.observation_space(), env.action_space()
        else:
            cfg = _env_config(env)
            obs_space, act_space = _env_spaces(env)
            if _obs_normalising_wrapper(env):
                raise ValueError(
                    f"agent {self.name!r} normalises raw observations itself; the env is wrapped in a "
                    "VecNormalize with norm_obs=True: evaluate it on the un-normalised env"
                )
        self._check_spaces(obs_space, act_space, cfg)

    def check_env_kwargs(self, env_kwargs: dict[str, Any] | None) -> None:
        """:meth:`check_env` for the env ``gym.make(ENV_ID, **env_kwargs)`` would build."""
        try:
            cfg = make_config(**(env_kwargs or {}))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"env_kwargs {env_kwargs!r} are not valid for {ENV_ID}: {exc}") from exc
        self.check_env(cfg)

    def _check_spaces(self, obs_space: spaces.Space, act_space: spaces.Space, cfg: EnvConfig | None) -> None:
        problems = []
        why = _box_difference(self.observation_space, obs_space)
        if why is not None:
            problems.append(
                f"observation space {_box_summary(self.observation_space)} (trained) vs "
                f"{_box_summary(obs_space)} (env): {why}"
            )
        why = _box_difference(self.action_space, act_space)
        if why is not None:
            problems.append(
                f"action space {_box_summary(self.action_space)} (trained) vs {_box_summary(act_space)} (env): {why}"
            )
        if not problems:
            return
        if cfg is not None:
            try:
                diff = differing_env_kwargs(self.trained_config, cfg)
            except (TypeError, ValueError):  # the agent's kwargs no longer valid for this env version
                diff = {}
            relevant = {k: v for k, v in diff.items() if k not in TASK_KWARGS}
            other = sorted(k for k in diff if k in TASK_KWARGS)
            if relevant:
                kw = "; ".join(f"{k}: trained with {a!r}, env has {b!r}" for k, (a, b) in relevant.items())
                problems.append(f"env kwargs that differ: {kw}"
                                + (f" (also differ, without changing the spaces: {', '.join(other)})"
                                   if other else ""))
            else:
                problems.append("no env kwarg that sets the spaces differs: the env's definition of its "
                                "spaces has changed since the agent was trained")
        raise ValueError(
            f"agent {self.name!r} ({self.algo}, trained with env_kwargs={self.env_kwargs!r}) does not fit "
            "this env: " + "; ".join(problems)
        )

    # ------------------------------------------------------------------ SB3 API
    def normalize_obs(self, observation: np.ndarray) -> np.ndarray:
        if self.normalizer is None:
            return np.asarray(observation, dtype=np.float32)
        return self.normalizer.normalize_obs(observation)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action(s) in ``[-1, 1]`` for RAW observation(s) of shape (obs_dim,) or (n, obs_dim)."""
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self._obs_dim:
            raise ValueError(
                f"agent {self.name!r} takes observations of shape ({self._obs_dim},) or (n, {self._obs_dim}) "
                f"(trained with preview_steps={self.preview_steps}), got {obs.shape}"
            )
        return self.model.predict(self.normalize_obs(obs), state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def __repr__(self) -> str:
        return f"TrainedAgent(name={self.name!r}, algo={self.algo!r}, env_kwargs={self.env_kwargs!r})"


# ---------------------------------------------------------------------- loading
def _read_config(folder: Path) -> dict[str, Any]:
    with open(folder / "config.yml", encoding="utf-8") as fh:
        cfg = yaml.safe_load(fh)
    if not isinstance(cfg, dict) or "algo" not in cfg:
        raise ValueError(f"{folder / 'config.yml'} is not an agent configuration (no 'algo' key)")
    return cfg


def load_normalizer(path: str | Path) -> Any:
    """The frozen ``VecNormalize`` statistics of ``path`` (no env attached: normalize_obs only)."""
    from stable_baselines3.common.vec_env import VecNormalize

    with open(path, "rb") as fh:
        norm = pickle.load(fh)
    if not isinstance(norm, VecNormalize):
        raise ValueError(f"{path} does not hold VecNormalize statistics (got {type(norm).__name__})")
    norm.training = False
    norm.norm_reward = False
    return norm


def load_agent(
    path: str | Path,
    env_kwargs: dict[str, Any] | None = None,
    device: str = "cpu",
) -> TrainedAgent:
    """Load the agent in folder ``path`` (see the module docstring).

    Args:
        path: a run folder, its ``best/`` folder or ``train/pretrained/<name>/``; a bare name is
            looked up in ``train/pretrained/``.
        env_kwargs: if given, the kwargs of the env the agent will be evaluated on: checked
            against the spaces it was trained on (``ValueError`` naming what differs).
        device: torch device of the model.

    Raises:
        FileNotFoundError: the folder lacks one of ``model.zip``, ``vecnormalize.pkl``, ``config.yml``.
        ValueError: a config that is not an agent's, or an ``env_kwargs`` env that does not fit.
    """
    folder = Path(path)
    if not folder.exists() and not folder.is_absolute() and len(folder.parts) == 1:
        if (PRETRAINED_DIR / folder).is_dir():
            folder = PRETRAINED_DIR / folder
    if folder.is_file() and folder.name == "model.zip":
        folder = folder.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"agent folder {str(path)!r} does not exist")
    missing = [f for f in AGENT_FILES if not (folder / f).is_file()]
    if missing:
        hint = ""
        if (folder / "checkpoints").is_dir() and "model.zip" in missing:
            hint = (" (the run has not finished: continue it with `ema-degradation train --resume -o "
                    f"{folder}`)")
        raise FileNotFoundError(f"agent folder {str(folder)!r} lacks {', '.join(missing)}{hint}")
    config = _read_config(folder)
    algo = config["algo"]
    classes = _algo_classes()
    if algo not in classes:
        raise ValueError(f"{folder / 'config.yml'}: algo must be one of {ALGOS}, got {algo!r}")
    model = classes[algo].load(folder / "model.zip", device=device)
    normalizer = load_normalizer(folder / "vecnormalize.pkl")
    name = config.get("name") or (f"{folder.parent.name}-best" if folder.name == "best" else folder.name)
    agent = TrainedAgent(model, normalizer, config, name=str(name), path=folder)
    if env_kwargs is not None:
        agent.check_env_kwargs(env_kwargs)
    return agent


def agent_thermal_model(folder: str | Path) -> str:
    """The ``thermal_model`` an agent folder was trained on (its ``config.yml``; default ``"linear"``)."""
    return str((_read_config(Path(folder)).get("env_kwargs") or {}).get("thermal_model", "linear"))


def find_agents(folder: str | Path = PRETRAINED_DIR) -> list[Path]:
    """Agent folders (holding model.zip, vecnormalize.pkl and config.yml) directly under ``folder``,
    sorted by name; ``[]`` if ``folder`` does not exist."""
    root = Path(folder)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and all((p / f).is_file() for f in AGENT_FILES))


# ---------------------------------------------------------------------- evaluation helper
def run_episodes(
    policy: Any | Callable[..., tuple[np.ndarray, Any]],
    env_kwargs: dict[str, Any] | None = None,
    seeds: Sequence[int] | Iterable[int] = range(10000, 10010),
    deterministic: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """One episode per seed, all in one batched env: ``(returns float64, lengths)``.

    ``policy``: an object with SB3's ``predict(obs, state, episode_start, deterministic)`` acting
    on raw observations (a :class:`TrainedAgent`, which is checked against the env first), or
    such a callable. Episode ``i`` is ``gym.make(ENV_ID, **env_kwargs)`` reset with ``seeds[i]``;
    returns are summed in float64 (``J = −return``).
    """
    from ema_env.sb3 import make_sb3_vec_env

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one episode")
    predict = policy.predict if hasattr(policy, "predict") else policy
    venv = make_sb3_vec_env(n_envs=len(seeds), seed=None, **(env_kwargs or {}))
    if isinstance(policy, TrainedAgent):
        policy.check_env(venv)
    n = len(seeds)
    if seeds == list(range(seeds[0], seeds[0] + n)):
        venv.seed(seeds[0])
    else:  # SB3's VecEnv keeps the seeds of the next reset in ``_seeds``
        venv._seeds = list(seeds)
    obs = venv.reset()
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    starts = np.ones(n, dtype=bool)
    state = None
    while active.any():
        action, state = predict(obs, state=state, episode_start=starts, deterministic=deterministic)
        obs, reward, dones, _ = venv.step(action)
        returns[active] += reward[active]
        lengths[active] += 1
        active &= ~dones
        starts = dones
    venv.close()
    return returns, lengths
