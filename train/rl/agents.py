"""Trained Stable-Baselines3 agents of ``EMADegradation-v0``, loaded for evaluation.

An agent folder (a run folder written by ``ema-degradation train``, its ``best/`` sub-folder, or a
shipped ``train/pretrained/<name>/``) holds ``model.zip``, ``vecnormalize.pkl`` (the frozen
observation normalisation) and ``config.yml`` (algorithm and env kwargs it was trained with)::

    from train.rl.agents import load_agent, find_agents
    agent = load_agent("train/pretrained/sac", env_kwargs={"episode_steps": 3000, "preview_steps": 20,
                                                          "action_limit": 10.0})
    action, _ = agent.predict(raw_obs, deterministic=True)   # raw env observations

:meth:`TrainedAgent.predict` has Stable-Baselines3's signature and applies the observation
normalisation itself, so ``stable_baselines3.common.evaluation.evaluate_policy(agent, env)`` runs
it on a plain (un-normalised) env like :class:`controllers.LQTPolicy`.

An agent only fits an env whose observation and action spaces equal the ones it was trained on
(``preview_steps`` sets the observation size, ``action_limit`` the meaning of the action and the
observation bounds): :meth:`TrainedAgent.check_env` (and ``load_agent(path, env_kwargs=...)``)
raise a ``ValueError`` naming both spaces and the env kwargs that differ.

Loading checks every file and raises :class:`AgentLoadError` (a :class:`train.errors.UsageError`)
naming the file and what is wrong with it: among others a ``vecnormalize.pkl`` whose settings
contradict ``config.yml``'s ``normalize``, or whose statistics do not match the fingerprint
``vecnormalize_sha256`` that ``ema-degradation train`` records in ``config.yml``
(:func:`normalizer_fingerprint`; folders without it, e.g. older runs, are not checked on that point). ``vecnormalize.pkl`` and ``model.zip`` are pickles:
load agent folders from sources you trust, as with any Stable-Baselines3 model.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from controllers.policy import check_episode_start, check_observation
from ema_env import ENV_ID
from ema_env.config import EnvConfig, env_config, make_config

from ..errors import UsageError
from ..io import read_yaml
from .algorithms import ALGOS, RESIDUAL, algorithm_class

if TYPE_CHECKING:
    from .residual import ResidualSettings

__all__ = [
    "AGENT_FILES",
    "TASK_KWARGS",
    "PRETRAINED_DIR",
    "AgentLoadError",
    "TrainedAgent",
    "load_agent",
    "load_normalizer",
    "check_normalizer",
    "normalizer_fingerprint",
    "FINGERPRINT_KEY",
    "find_agents",
    "agent_thermal_model",
    "read_agent_config",
]

#: Files of an agent folder.
AGENT_FILES = ("model.zip", "vecnormalize.pkl", "config.yml")
PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "pretrained"

#: Env kwargs that set the task or the episode distribution but neither space nor the action
#: scale: an agent may be evaluated with other values of these.
TASK_KWARGS = frozenset(
    {"task", "Q", "R", "Q1", "S_N", "P_N", "reference", "reference_kwargs", "episode_steps",
     "terminal_cost", "initial_state", "thermal_model"}
)


class AgentLoadError(UsageError):
    """An agent folder, or one of its files, that cannot be loaded (the message says which and why)."""


# ---------------------------------------------------------------------- env inspection
def _env_spaces(env: Any) -> tuple[spaces.Space, spaces.Space]:
    """(single) observation and action spaces of ``env``."""
    if hasattr(env, "single_observation_space"):  # gymnasium vector env
        return env.single_observation_space, env.single_action_space
    return env.observation_space, env.action_space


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
        frame_stack: frames the model sees at once (the ``frame_stack`` hyperparameter, SB3's
            ``VecFrameStack``: the last ``n`` observations, oldest first, zeros before the
            episode's first, then normalised); :meth:`predict` keeps that stack itself.
        observation_space, action_space: the spaces of one env step it was trained on (one frame).
    """

    def __init__(
        self,
        model: Any,
        normalizer: Any,
        config: dict[str, Any],
        name: str = "agent",
        path: Path | None = None,
        trained_config: EnvConfig | None = None,
    ) -> None:
        self.model = model
        self.normalizer = normalizer
        self.config = config
        self.algo: str = str(config.get("algo", type(model).__name__.lower()))
        self.env_kwargs: dict[str, Any] = dict(config.get("env_kwargs") or {})
        self.name = name
        self.path = path
        hp = config.get("hyperparams") or {}
        self.frame_stack = int(hp.get("frame_stack", 1))
        #: :class:`~train.rl.residual.ResidualSettings` of a residual agent, else None
        self.residual: ResidualSettings | None = None
        if self.algo in RESIDUAL:
            from .residual import residual_settings

            self.residual = residual_settings(hp)
        stacked = model.observation_space
        frame = int(np.prod(stacked.shape)) // self.frame_stack  # one frame of what the model sees
        d = frame - (1 if self.residual else 0)  # of what the env shows
        # one frame's bounds: SB3's VecFrameStack repeats each bound (np.repeat), while the data
        # are the frames one after the other
        self.observation_space: spaces.Box = (
            stacked if d == frame and self.frame_stack == 1 else
            spaces.Box(stacked.low[:: self.frame_stack][:d], stacked.high[:: self.frame_stack][:d],
                       dtype=stacked.dtype))
        self._frame = frame
        self._base: Any = None
        self.action_space: spaces.Box = model.action_space
        self._obs_dim = d
        self._stack: np.ndarray | None = None
        self._trained_config: EnvConfig | None = trained_config

    # ------------------------------------------------------------------ interface
    @property
    def trained_config(self) -> EnvConfig:
        """The :class:`EnvConfig` of the env it was trained on (built from ``env_kwargs``)."""
        if self._trained_config is None:
            self._trained_config = make_config(**self.env_kwargs)
        return self._trained_config

    @property
    def preview_steps(self) -> int:
        return self.trained_config.preview_steps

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
            try:
                cfg = env_config(env)
            except ValueError:
                cfg = None
            obs_space, act_space = _env_spaces(env)
            vecnorm = None
            if hasattr(env, "step_async"):  # an SB3 VecEnv: SB3 is imported already
                from stable_baselines3.common.vec_env import unwrap_vec_normalize

                vecnorm = unwrap_vec_normalize(env)
            if vecnorm is not None and vecnorm.norm_obs:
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
        """Raw (stacked, with ``frame_stack > 1``) observations normalised with the frozen
        statistics (float32)."""
        if self.normalizer is None:
            return np.asarray(observation, dtype=np.float32)
        return self.normalizer.normalize_obs(observation)

    def act_stacked(self, stacked: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions for raw stacked observations (n, frame_stack · obs_dim), oldest frame first
        (normalised, then SB3's ``predict``)."""
        action, _ = self.model.predict(self.normalize_obs(np.asarray(stacked)), deterministic=deterministic)
        return action

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action(s) in ``[-1, 1]`` for RAW observation(s) of shape (obs_dim,) or (n, obs_dim).

        A plain agent acts on each observation alone. With ``frame_stack > 1`` the stack of the
        last frames is kept here, and a residual agent's base controller keeps its own state:
        both start again where ``episode_start`` ((n,) booleans) is true and at the first call.
        The agent does not see the env: pass ``episode_start`` at every reset (SB3's
        ``evaluate_policy`` does).

        Raises:
            ValueError: an observation of the wrong shape or with NaN/inf entries; an
                ``episode_start`` that is not (n,) booleans.
        """
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self._obs_dim:
            raise ValueError(
                f"agent {self.name!r} takes observations of shape ({self._obs_dim},) or (n, {self._obs_dim}) "
                f"(trained with preview_steps={self.preview_steps}), got {obs.shape}"
            )
        rows = obs.reshape(-1, self._obs_dim)
        n = rows.shape[0]
        if rows.dtype.kind not in "fiub":
            raise ValueError(f"agent {self.name!r}: observation must be real numbers, got dtype {rows.dtype.name}")
        try:
            check_observation(rows)
        except ValueError as exc:
            raise ValueError(f"agent {self.name!r}: {exc}") from None
        given = check_episode_start(episode_start, n, obs.ndim == 2)
        if self.frame_stack == 1 and self.residual is None:
            return self.model.predict(self.normalize_obs(obs), state=state, episode_start=given,
                                      deterministic=deterministic)
        fresh = self._stack is None or self._stack.shape[0] != n
        if fresh:
            self._stack = np.zeros((n, self.frame_stack * self._frame), dtype=np.float64)
        starts = np.ones(n, dtype=bool) if fresh else (np.zeros(n, dtype=bool) if given is None else given)
        self._stack[starts] = 0.0
        frame = rows.astype(np.float64)
        if self.residual is not None:  # the base controller's action, designed for the trained env
            from .residual import BaseController

            if fresh or self._base is None or self._base.rows != n:
                self._base = BaseController(self.trained_config, self.residual.base, n, self.residual.base_preview_steps)
            a_base = self._base.act(frame)
            frame = np.concatenate([frame, a_base[:, None]], axis=1)
        self._stack = push_frame(self._stack, frame)
        action = np.asarray(self.act_stacked(self._stack, deterministic=deterministic), dtype=np.float64)
        if self.residual is not None:
            action = np.clip(a_base[:, None] + self.residual.scale * action, -1.0, 1.0).astype(np.float32)
        return (action if obs.ndim == 2 else action[0]), state

    def __repr__(self) -> str:
        return f"TrainedAgent(name={self.name!r}, algo={self.algo!r}, env_kwargs={self.env_kwargs!r})"


def push_frame(stack: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The stack (n, k·d) with its oldest frame dropped and ``frame`` (n, d) appended (SB3's
    ``VecFrameStack`` order: oldest first)."""
    d = frame.shape[1]
    out = np.empty_like(stack)
    out[:, :-d] = stack[:, d:]
    out[:, -d:] = frame
    return out


# ---------------------------------------------------------------------- loading
def read_agent_config(folder: str | Path) -> dict[str, Any]:
    """The ``config.yml`` of an agent folder, checked (:class:`AgentLoadError` naming what is wrong)."""
    path = Path(folder) / "config.yml"
    try:
        cfg = read_yaml(path, "agent configuration")
    except UsageError as exc:
        raise AgentLoadError(str(exc)) from None
    if not isinstance(cfg, dict) or "algo" not in cfg:
        raise AgentLoadError(f"{path} is not an agent configuration (no 'algo' key)")
    if cfg["algo"] not in ALGOS:
        raise AgentLoadError(f"{path}: algo must be one of {ALGOS}, got {cfg['algo']!r}")
    env_kwargs = cfg.get("env_kwargs")
    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise AgentLoadError(f"{path}: env_kwargs must be a mapping, got {env_kwargs!r}")
    return cfg


#: The ``config.yml`` key holding :func:`normalizer_fingerprint` of the folder's ``vecnormalize.pkl``.
FINGERPRINT_KEY = "vecnormalize_sha256"
#: ``VecNormalize`` settings that a run's ``config.yml`` records under ``normalize``.
_NORMALIZE_SETTINGS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")


def normalizer_fingerprint(norm: Any) -> str:
    """sha256 (hex) of ``VecNormalize`` statistics: ``norm_obs``, ``clip_obs``, ``epsilon`` and the
    observation ``mean``, ``var``, ``count`` as float64 bytes (what :meth:`TrainedAgent.predict` uses)."""
    import hashlib

    state = vars(norm)  # getattr would recurse into a missing venv
    h = hashlib.sha256()
    h.update(b"norm_obs=%d;" % bool(state.get("norm_obs")))
    h.update(np.asarray([state.get("clip_obs"), state.get("epsilon")], dtype=np.float64).tobytes())
    rms = state.get("obs_rms")
    for key, r in (sorted(rms.items()) if isinstance(rms, dict) else [("", rms)]):
        h.update(f"obs_rms{key}:".encode())
        if r is not None:
            for a in (r.mean, r.var, r.count):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _setting_differs(recorded: Any, actual: Any) -> bool:
    if isinstance(recorded, bool) or isinstance(actual, bool):
        return type(recorded) is not type(actual) or recorded != actual
    try:
        return not np.isclose(float(recorded), float(actual), rtol=1e-9, atol=0.0)
    except (TypeError, ValueError):
        return True


def check_normalizer(norm: Any, config: dict[str, Any], path: str | Path) -> None:
    """Raise unless the ``VecNormalize`` ``norm`` (loaded from ``path``, before
    :func:`load_normalizer` freezes it) agrees with its folder's ``config.yml`` (``config``).

    Checked: every setting ``config.yml`` records under ``normalize`` (``norm_obs``,
    ``norm_reward``, ``clip_obs``, ``clip_reward``, ``gamma``, ``epsilon``) equals the pickle's, and,
    if ``config.yml`` records ``vecnormalize_sha256`` (written by ``ema-degradation train``), the
    statistics' :func:`normalizer_fingerprint` equals it. Folders without either key (older runs,
    other tools' logs) are not checked on that point.

    Raises:
        AgentLoadError: naming ``path``, the setting and both values, or the fingerprint mismatch.
    """
    state = vars(norm)
    recorded = config.get("normalize")
    if isinstance(recorded, dict):
        bad = [f"{key}: config.yml says {recorded[key]!r}, the file has {state.get(key)!r}"
               for key in _NORMALIZE_SETTINGS if key in recorded and _setting_differs(recorded[key], state.get(key))]
        if bad:
            raise AgentLoadError(f"{path} contradicts its folder's config.yml ({'; '.join(bad)}): the files do not "
                                 "belong together")
    expected = config.get(FINGERPRINT_KEY)
    if expected is not None and normalizer_fingerprint(norm) != str(expected):
        raise AgentLoadError(f"{path}: its statistics do not match the fingerprint in config.yml "
                             f"({FINGERPRINT_KEY}): the file was swapped or edited")


def load_normalizer(path: str | Path, config: dict[str, Any] | None = None) -> Any:
    """The frozen ``VecNormalize`` statistics of ``path`` (no env attached: normalize_obs only).

    ``config``: the folder's ``config.yml``, if the file is to be checked against it
    (:func:`check_normalizer`).

    Raises:
        AgentLoadError: the file is missing, not a pickle of ``VecNormalize`` statistics, or its
            statistics are not finite; with ``config``: it contradicts ``config.yml``'s ``normalize``
            settings or its ``vecnormalize_sha256`` fingerprint.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            norm = pickle.load(fh)
    except OSError as exc:
        raise AgentLoadError(f"cannot read {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001 - unpickling garbage raises almost anything
        raise AgentLoadError(f"{path} is not VecNormalize statistics ({type(exc).__name__}: {exc})") from None
    if not isinstance(norm, VecNormalize):
        raise AgentLoadError(f"{path} does not hold VecNormalize statistics (got {type(norm).__name__})")
    rms = vars(norm).get("obs_rms")  # absent with norm_obs=False (getattr would recurse: no venv attached)
    if norm.norm_obs and (rms is None or not np.all(np.isfinite(rms.mean)) or not np.all(np.isfinite(rms.var))
                          or np.any(np.asarray(rms.var) < 0)):
        raise AgentLoadError(f"{path}: the observation statistics are not finite (NaN/inf mean or variance)")
    if config is not None:
        check_normalizer(norm, config, path)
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
        AgentLoadError: a missing folder or file, a file that cannot be read or is not what it
            should be, env kwargs in ``config.yml`` that the env rejects, a model whose spaces do
            not match them, normalisation statistics of another size or not finite, statistics
            whose settings contradict ``config.yml``'s ``normalize`` or that do not match its
            ``vecnormalize_sha256`` fingerprint (:func:`check_normalizer`).
        ValueError: an ``env_kwargs`` env that does not fit.
    """
    folder = Path(path)
    if not folder.exists() and not folder.is_absolute() and len(folder.parts) == 1:
        if (PRETRAINED_DIR / folder).is_dir():
            folder = PRETRAINED_DIR / folder
    if folder.is_file() and folder.name == "model.zip":
        folder = folder.parent
    if not folder.is_dir():
        raise AgentLoadError(f"agent folder {str(path)!r} does not exist")
    missing = [f for f in AGENT_FILES if not (folder / f).is_file()]
    if missing:
        hint = ""
        if (folder / "checkpoints").is_dir() and "model.zip" in missing:
            hint = (" (the run has not finished: continue it with `ema-degradation train --resume -o "
                    f"{folder}`)")
        raise AgentLoadError(f"agent folder {str(folder)!r} lacks {', '.join(missing)}{hint}")
    config = read_agent_config(folder)
    env_kw = dict(config.get("env_kwargs") or {})
    try:
        trained = make_config(**env_kw)
    except (TypeError, ValueError) as exc:
        raise AgentLoadError(f"{folder / 'config.yml'}: its env_kwargs are not valid for this env: {exc}") from None
    try:
        model = algorithm_class(config["algo"]).load(folder / "model.zip", device=device)
    except Exception as exc:  # noqa: BLE001 - a damaged zip/pickle raises almost anything
        raise AgentLoadError(f"{folder / 'model.zip'} is not a loadable {config['algo']} model "
                             f"({type(exc).__name__}: {exc})") from None
    normalizer = load_normalizer(folder / "vecnormalize.pkl", config)
    stack = int((config.get("hyperparams") or {}).get("frame_stack", 1))
    obs_shape = ((trained.observation_space().shape[0] + (1 if config["algo"] in RESIDUAL else 0)) * stack,)
    if model.observation_space.shape != obs_shape:
        raise AgentLoadError(
            f"{folder}: model.zip takes observations of shape {model.observation_space.shape}, but config.yml's "
            f"env_kwargs give {obs_shape} (preview_steps={trained.preview_steps}): the files do not belong together"
        )
    if normalizer.norm_obs and np.shape(normalizer.obs_rms.mean) != obs_shape:
        raise AgentLoadError(
            f"{folder / 'vecnormalize.pkl'}: statistics of shape {np.shape(normalizer.obs_rms.mean)}, the model "
            f"takes {obs_shape}: the files do not belong together"
        )
    name = config.get("name") or (f"{folder.parent.name}-best" if folder.name == "best" else folder.name)
    agent = TrainedAgent(model, normalizer, config, name=str(name), path=folder, trained_config=trained)
    if env_kwargs is not None:
        agent.check_env_kwargs(env_kwargs)
    return agent


def agent_thermal_model(folder: str | Path) -> str:
    """The ``thermal_model`` an agent folder was trained on (its ``config.yml``; default ``"linear"``)."""
    return str((read_agent_config(Path(folder)).get("env_kwargs") or {}).get("thermal_model", "linear"))


def find_agents(folder: str | Path = PRETRAINED_DIR) -> list[Path]:
    """Agent folders (holding model.zip, vecnormalize.pkl and config.yml) directly under ``folder``,
    sorted by name; ``[]`` if ``folder`` does not exist."""
    root = Path(folder)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and all((p / f).is_file() for f in AGENT_FILES))
