"""Trained Stable-Baselines3 agents of ``EMADegradation-v0``, loaded for evaluation.

An agent folder (a run folder written by ``ema-degradation train``, its ``best/`` sub-folder, or a
shipped ``train/pretrained/<name>/``) holds ``model.zip``, ``vecnormalize.pkl`` (the frozen
observation normalisation) and ``config.yml`` (algorithm and env kwargs it was trained with).
A log folder of rl-baselines3-zoo (``logs/<algo>/EMADegradation-v0_<n>/``, written by
``python -m rl_zoo3.train``) is an agent folder too: its ``EMADegradation-v0.zip`` (or, named as a
file, its ``best_model.zip``), ``EMADegradation-v0/vecnormalize.pkl`` (absent when trained without
``normalize``) and ``EMADegradation-v0/config.yml``/``args.yml`` (the zoo's hyperparameters and
command-line arguments: the algorithm, and the env kwargs, those of ``args.yml`` replacing those of
``config.yml`` when given, as the zoo does) are read into the same :class:`TrainedAgent`
(:func:`agent_files` says which layout a folder has). An agent is named by its folder
(``train/pretrained/sac`` is ``sac``, a run's ``best/`` is ``<run>-best``, a zoo folder
``<algo>_EMADegradation-v0_<n>``); the run name its ``config.yml`` records is kept as
:attr:`TrainedAgent.run_name`::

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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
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
    "ZOO_MODEL",
    "ZOO_BEST_MODEL",
    "AgentFiles",
    "agent_files",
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
    "is_agent_folder",
    "read_zoo_yaml",
    "agent_thermal_model",
    "read_agent_config",
]

#: Files of an agent folder.
AGENT_FILES = ("model.zip", "vecnormalize.pkl", "config.yml")
#: The final model of an rl-baselines3-zoo log folder, and the best one (with its EvalCallback).
ZOO_MODEL = f"{ENV_ID}.zip"
ZOO_BEST_MODEL = "best_model.zip"
#: rl-baselines3-zoo's sub-folder of a log folder with vecnormalize.pkl, config.yml and args.yml.
ZOO_PARAMS = ENV_ID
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
        name: the agent's name (its folder's name, ``<run>-best`` for a run's best model,
            ``<algo>_<folder>`` for an rl-baselines3-zoo log folder).
        run_name: the run name ``config.yml`` records (``ema-degradation train``'s ``name``), None
            if it records none (a zoo folder).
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
        self.run_name: str | None = None if config.get("name") is None else str(config["name"])
        self.path = path
        hp = config.get("hyperparams") or {}
        self.frame_stack = int(hp.get("frame_stack", 1))
        #: :class:`~train.rl.residual.ResidualSettings` of a residual agent, else None
        self.residual: ResidualSettings | None = None
        if self.algo in RESIDUAL:
            from .residual import ResidualSettings

            self.residual = ResidualSettings.from_hyperparams(hp)
        stacked = model.observation_space
        frame = int(np.prod(stacked.shape)) // self.frame_stack  # one frame of what the model sees
        d = frame - (1 if self.residual else 0)  # of what the env shows
        # one frame's bounds: SB3's VecFrameStack repeats each bound (np.repeat), while the data
        # are the frames one after the other
        self.observation_space: spaces.Box = (
            stacked if d == frame and self.frame_stack == 1 else
            spaces.Box(stacked.low[:: self.frame_stack][:d], stacked.high[:: self.frame_stack][:d],
                       dtype=stacked.dtype))
        self.action_space: spaces.Box = model.action_space
        self._obs_dim = d
        self._rows: Any = None  # predict's AgentRows (its frame stacks, its base)
        self._deterministic = True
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
        self._deterministic = deterministic
        if self._rows is None or self._rows.rows != n:  # the acting path of the evaluation, with SB3's model
            from .agent_rows import AgentRows

            self._rows = AgentRows(self, n, actor=lambda x: self.act_stacked(x, deterministic=self._deterministic))
        elif given is not None and given.any():
            self._rows.start(rows=np.flatnonzero(given))
        action = np.asarray(self._rows.actions(rows.astype(np.float64), rows), dtype=np.float32)
        return (action if obs.ndim == 2 else action[0]), state

    def rows(self, config: EnvConfig | None = None, n: int = 1) -> Any:
        """This agent on ``n`` rows of ``config`` for the rollout engine
        (:class:`train.rl.agent_rows.AgentRows`, through the numpy copy of its actor)."""
        from .agent_rows import AgentRows

        return AgentRows(self, n, config)

    def __repr__(self) -> str:
        return f"TrainedAgent(name={self.name!r}, algo={self.algo!r}, env_kwargs={self.env_kwargs!r})"


# ---------------------------------------------------------------------- loading
@dataclass(frozen=True)
class AgentFiles:
    """Where the files of an agent folder are (:func:`agent_files`; nothing is read yet).

    Attributes:
        folder: the agent folder.
        layout: ``"project"`` (``ema-degradation train``'s) or ``"zoo"`` (an rl-baselines3-zoo log folder).
        model: the model zip (``model.zip``; the zoo's ``EMADegradation-v0.zip`` or ``best_model.zip``).
        vecnormalize: the ``VecNormalize`` statistics.
        config: the configuration (``config.yml``; the zoo's ``EMADegradation-v0/config.yml``).
        args: the zoo's ``EMADegradation-v0/args.yml`` (None for the project's layout).
    """

    folder: Path
    layout: str
    model: Path
    vecnormalize: Path
    config: Path
    args: Path | None = None


def _is_zoo_folder(folder: Path) -> bool:
    """``folder`` has rl-baselines3-zoo's layout (its model zip or its ``EMADegradation-v0/``), not the project's."""
    return not (folder / "config.yml").is_file() and ((folder / ZOO_MODEL).is_file() or (folder / ZOO_PARAMS).is_dir())


def agent_files(path: str | Path) -> AgentFiles:
    """The files of the agent at ``path``, in either layout (module docstring): an agent folder, a
    bare name (a folder of ``train/pretrained/``), a model zip (its folder; the zoo's
    ``best_model.zip``: that model) or the zoo's ``EMADegradation-v0/`` sub-folder (its log folder).

    Raises:
        AgentLoadError: the folder does not exist, or a file that is not an agent's model zip.
    """
    folder, model = Path(path), None
    if not folder.exists() and not folder.is_absolute() and len(folder.parts) == 1:
        if (PRETRAINED_DIR / folder).is_dir():
            folder = PRETRAINED_DIR / folder
    if folder.is_file():
        if folder.name not in ("model.zip", ZOO_MODEL, ZOO_BEST_MODEL):
            raise AgentLoadError(f"agent {str(path)!r} is a file; accepted: an agent folder, its model.zip, or an "
                                 f"rl-baselines3-zoo log folder's {ZOO_MODEL} or {ZOO_BEST_MODEL}")
        folder, model = folder.parent, folder
    elif folder.name == ZOO_PARAMS and (folder / "args.yml").is_file():
        folder = folder.parent
    if not folder.is_dir():
        raise AgentLoadError(f"agent folder {str(path)!r} does not exist")
    if _is_zoo_folder(folder):
        params = folder / ZOO_PARAMS
        return AgentFiles(folder, "zoo", model or folder / ZOO_MODEL, params / "vecnormalize.pkl",
                          params / "config.yml", params / "args.yml")
    return AgentFiles(folder, "project", folder / "model.zip", folder / "vecnormalize.pkl", folder / "config.yml")


class _ZooLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads the one Python tag rl-baselines3-zoo writes: an
    ``OrderedDict`` (a list of ``[key, value]`` pairs), read as a ``dict``. No other tag constructs
    an object."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    args = loader.construct_sequence(node, deep=True) if isinstance(node, yaml.SequenceNode) else None
    pairs = args[0] if args and len(args) == 1 else (None if args else [])
    if not isinstance(pairs, list) or not all(isinstance(kv, list) and len(kv) == 2 for kv in pairs):
        raise yaml.constructor.ConstructorError(None, None, "an OrderedDict that is not a list of [key, value] pairs",
                                                node.start_mark)
    return dict((k, v) for k, v in pairs)


_ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def read_zoo_yaml(path: str | Path, what: str) -> dict[str, Any]:
    """A ``config.yml``/``args.yml`` of rl-baselines3-zoo (:class:`_ZooLoader`), as a mapping.

    Raises:
        AgentLoadError: naming ``what`` and ``path``: it cannot be read, is not YAML, holds another
            Python tag, or is not a mapping.
    """
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_ZooLoader)  # noqa: S506 - a SafeLoader
    except OSError as exc:
        raise AgentLoadError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise AgentLoadError(f"{what} {path} is not a text (YAML) file") from None
    except yaml.YAMLError as exc:
        raise AgentLoadError(f"{what} {path} is not what rl_zoo3.train writes: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise AgentLoadError(f"{what} {path} is not a mapping (got {type(data).__name__})")
    return data


#: Keys of the zoo's ``config.yml`` that are not the algorithm's hyperparameters.
_ZOO_NOT_HYPERPARAMS = ("env_kwargs", "normalize", "n_envs", "n_timesteps")


def _zoo_config(files: AgentFiles) -> dict[str, Any]:
    """The configuration of a zoo log folder in the project's shape (``algo``, ``env_kwargs``,
    ``hyperparams``, ``normalize``, ``seed``, ``n_timesteps``), with ``zoo_normalize``: whether the
    zoo normalised (then ``vecnormalize.pkl`` is required).

    Raises:
        AgentLoadError: ``config.yml`` missing or unreadable; trained on another env; an algorithm
            this project cannot load; env kwargs that are not a mapping; ``normalize`` that is not
            what the zoo accepts; ``frame_stack`` > 1 (the zoo normalises each frame, then stacks).
    """
    from .hyperparams import normalize_kwargs

    if not files.config.is_file():
        raise AgentLoadError(f"rl-baselines3-zoo log folder {str(files.folder)!r} lacks {ZOO_PARAMS}/config.yml "
                             "(the hyperparameters rl_zoo3.train writes beside vecnormalize.pkl)")
    hp = read_zoo_yaml(files.config, "rl-baselines3-zoo hyperparameters")
    args = read_zoo_yaml(files.args, "rl-baselines3-zoo arguments") if files.args and files.args.is_file() else {}
    env = args.get("env", ENV_ID)
    if env != ENV_ID:
        raise AgentLoadError(f"{files.args}: the agent was trained on env {env!r}, not {ENV_ID}")
    algo = args.get("algo") or files.folder.parent.name
    if algo not in ALGOS:
        source = files.args if "algo" in args else f"{files.folder} (the algorithm: its parent folder's name)"
        raise AgentLoadError(f"{source}: algo must be one of {ALGOS}, got {algo!r}")
    env_kwargs = args.get("env_kwargs") or hp.get("env_kwargs") or {}  # the zoo: the command line's replace the file's
    if not isinstance(env_kwargs, dict):
        raise AgentLoadError(f"{files.config}: env_kwargs must be a mapping, got {env_kwargs!r}")
    stack = hp.get("frame_stack", 1)
    if stack not in (None, 1):
        raise AgentLoadError(f"{files.config}: frame_stack {stack!r}: an agent the zoo trained with stacked frames "
                             "(each frame normalised, then stacked) is not supported; accepted: frame_stack 1")
    zoo_normalize = hp.get("normalize", False)  # the zoo's default: no VecNormalize
    gamma = hp.get("gamma")
    try:
        norm = normalize_kwargs(algo, {"normalize": zoo_normalize, "gamma": 0.99 if gamma is None else gamma})
    except UsageError as exc:
        raise AgentLoadError(f"{files.config}: {exc}") from None
    steps = args.get("n_timesteps")
    return {
        "algo": algo,
        "env_id": ENV_ID,
        "seed": args.get("seed"),
        "n_timesteps": steps if isinstance(steps, int) and steps > 0 else hp.get("n_timesteps"),
        "env_kwargs": dict(env_kwargs),
        "hyperparams": {k: v for k, v in hp.items() if k not in _ZOO_NOT_HYPERPARAMS},
        "normalize": norm,
        "zoo_normalize": bool(zoo_normalize),
        "layout": "rl-baselines3-zoo",
    }


def _check_config(cfg: Any, path: Path) -> dict[str, Any]:
    """A project ``config.yml``'s content, checked (``algo`` one of :data:`ALGOS`, ``env_kwargs`` a mapping)."""
    if not isinstance(cfg, dict) or "algo" not in cfg:
        raise AgentLoadError(f"{path} is not an agent configuration (no 'algo' key)")
    if cfg["algo"] not in ALGOS:
        raise AgentLoadError(f"{path}: algo must be one of {ALGOS}, got {cfg['algo']!r}")
    env_kwargs = cfg.get("env_kwargs")
    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise AgentLoadError(f"{path}: env_kwargs must be a mapping, got {env_kwargs!r}")
    return cfg


def read_agent_config(folder: str | Path) -> dict[str, Any]:
    """The configuration of an agent folder (``config.yml``; a zoo log folder's ``config.yml`` and
    ``args.yml`` in the same shape), checked (:class:`AgentLoadError` naming what is wrong)."""
    files = agent_files(folder)
    if files.layout == "zoo":
        return _zoo_config(files)
    try:
        cfg = read_yaml(files.config, "agent configuration")
    except UsageError as exc:
        raise AgentLoadError(str(exc)) from None
    return _check_config(cfg, files.config)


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
        path: a run folder, its ``best/`` folder, ``train/pretrained/<name>/`` or an
            rl-baselines3-zoo log folder (:func:`agent_files`); a bare name is looked up in
            ``train/pretrained/``.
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
    files = agent_files(path)
    folder = files.folder
    if files.layout == "zoo":
        config = _zoo_config(files)
        needed = [files.model, *([files.vecnormalize] if config["zoo_normalize"] else [])]
        missing = [str(f.relative_to(folder)) for f in needed if not f.is_file()]
        if missing:
            raise AgentLoadError(f"rl-baselines3-zoo log folder {str(folder)!r} lacks {', '.join(missing)}")
        name = f"{config['algo']}_{folder.name}" + ("-best" if files.model.name == ZOO_BEST_MODEL else "")
    else:
        missing = [f for f in AGENT_FILES if not (folder / f).is_file()]
        if missing:
            hint = ""
            if (folder / "checkpoints").is_dir() and "model.zip" in missing:
                hint = (" (the run has not finished: continue it with `ema-degradation train --resume -o "
                        f"{folder}`)")
            raise AgentLoadError(f"agent folder {str(folder)!r} lacks {', '.join(missing)}{hint}")
        config = read_agent_config(folder)
        name = f"{folder.parent.name}-best" if folder.name == "best" else folder.name
    env_kw = dict(config.get("env_kwargs") or {})
    try:
        trained = make_config(**env_kw)
    except (TypeError, ValueError) as exc:
        raise AgentLoadError(f"{files.config}: its env_kwargs are not valid for this env: {exc}") from None
    try:
        model = algorithm_class(config["algo"]).load(files.model, device=device)
    except Exception as exc:  # noqa: BLE001 - a damaged zip/pickle raises almost anything
        raise AgentLoadError(f"{files.model} is not a loadable {config['algo']} model "
                             f"({type(exc).__name__}: {exc})") from None
    normalizer = load_normalizer(files.vecnormalize, config) if files.vecnormalize.is_file() else None
    stack = int((config.get("hyperparams") or {}).get("frame_stack", 1))
    obs_shape = ((trained.observation_space().shape[0] + (1 if config["algo"] in RESIDUAL else 0)) * stack,)
    if model.observation_space.shape != obs_shape:
        raise AgentLoadError(
            f"{folder}: {files.model.name} takes observations of shape {model.observation_space.shape}, but "
            f"{files.config.name}'s env_kwargs give {obs_shape} (preview_steps={trained.preview_steps}): the files "
            "do not belong together"
        )
    if normalizer is not None and normalizer.norm_obs and np.shape(normalizer.obs_rms.mean) != obs_shape:
        raise AgentLoadError(
            f"{files.vecnormalize}: statistics of shape {np.shape(normalizer.obs_rms.mean)}, the model "
            f"takes {obs_shape}: the files do not belong together"
        )
    agent = TrainedAgent(model, normalizer, config, name=name, path=folder, trained_config=trained)
    if env_kwargs is not None:
        agent.check_env_kwargs(env_kwargs)
    return agent


def agent_thermal_model(folder: str | Path) -> str:
    """The ``thermal_model`` an agent folder was trained on (its ``config.yml``; default ``"linear"``)."""
    return str((read_agent_config(Path(folder)).get("env_kwargs") or {}).get("thermal_model", "linear"))


def is_agent_folder(folder: str | Path) -> bool:
    """``folder`` holds an agent: the project's three files, or an rl-baselines3-zoo log folder's
    model zip and ``EMADegradation-v0/config.yml``."""
    folder = Path(folder)
    if not folder.is_dir():
        return False
    if _is_zoo_folder(folder):
        return (folder / ZOO_MODEL).is_file() and (folder / ZOO_PARAMS / "config.yml").is_file()
    return all((folder / f).is_file() for f in AGENT_FILES)


def find_agents(folder: str | Path = PRETRAINED_DIR) -> list[Path]:
    """Agent folders (:func:`is_agent_folder`, either layout) directly under ``folder``, and those of a
    zoo's log folder ``logs/<algo>/EMADegradation-v0_<n>/`` given as ``logs`` or ``logs/<algo>``,
    sorted by path; ``[folder]`` if it is an agent folder itself; ``[]`` if it does not exist."""
    root = Path(folder)
    if not root.is_dir():
        return []
    if is_agent_folder(root):
        return [root]
    found = []
    for p in sorted(root.iterdir()):
        if is_agent_folder(p):
            found.append(p)
        elif p.is_dir() and p.name in ALGOS:  # logs/<algo>/ of the zoo
            found += [q for q in sorted(p.iterdir()) if _is_zoo_folder(q) and is_agent_folder(q)]
    return found
