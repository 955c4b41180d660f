"""Hyperparameters in the format of rl-baselines3-zoo: reading, checking, and turning them into an
algorithm's constructor arguments.

A file ``train/hyperparams/<algo>.yml`` maps an env id to a mapping of: ``n_envs``,
``n_timesteps``, ``policy``, ``normalize`` (bool, a mapping or a ``"dict(...)"`` string of
``VecNormalize`` keywords), ``env_kwargs``, ``eval_env_kwargs``, ``policy_kwargs`` (a mapping or a
string such as ``"dict(net_arch=[64, 64])"``), ``lin_<x>`` linear schedules, ``noise_type`` /
``noise_std`` for TD3/SAC, ``frame_stack`` (SB3's ``VecFrameStack`` of the raw observations, then
normalised; the zoo normalises each frame, then stacks), ``vec_env_wrapper`` (the zoo's key; only
``train.rl.wrappers.ScaledReward`` with ``scale``/``clip``, read as ``reward_scale``/``reward_clip``),
any keyword of the algorithm's constructor, and extensions:
``reward_scale`` and ``reward_clip`` (training reward ``clip(scale · r, ±clip)``),
for ``--algo ars`` ``common_episodes`` (all candidates of an iteration on the same episodes,
:class:`train.rl.wrappers.CommonEpisodes`), and for ``--algo residual_lspi`` ``base``,
``residual_scale`` and ``base_preview_steps`` (:mod:`train.rl.residual`).

The keys rl-baselines3-zoo does not know may stand in a second top-level entry,
``ema-degradation:`` (:data:`PROJECT_SECTION`), which the zoo ignores (it reads only the env id's
entry): ``python -m rl_zoo3.train ... -conf train/hyperparams/<algo>.yml`` then trains from the
same file. :func:`load_hyperparams` merges the two entries (a key in both is refused).

The strings of ``policy_kwargs`` and ``normalize`` are read from their syntax tree, never run:
literals, ``dict(...)`` and the names of :data:`SAFE_ACTIVATIONS` (``nn.Tanh``…) and
:data:`SAFE_OPTIMIZERS` (``th.optim.Adam``…); every such string of rl-baselines3-zoo's own files
reads as it does there, anything else is refused naming the key.

Values are checked against the ranges the algorithms document (:data:`RANGES`), so that
``gamma: 5`` or ``batch_size: -3`` is refused before training rather than accepted silently.
Every error is a :class:`train.errors.UsageError` naming the key and its source.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any

import numpy as np

from ema_env import ENV_ID
from ema_env.validate import boolean

from ..errors import UsageError
from ..io import read_yaml
from .algorithms import OFF_POLICY, RESIDUAL, algorithm_class

__all__ = [
    "HYPERPARAMS_DIR",
    "algo_default",
    "PROJECT_SECTION",
    "PROJECT_KEYS",
    "SCALED_REWARD",
    "zoo_file",
    "ZOO_KEYS",
    "RANGES",
    "load_hyperparams",
    "accepted_hyperparams",
    "check_hyperparams",
    "check_candidate_rows",
    "normalize_kwargs",
    "algo_kwargs",
    "reward_scaling",
]

HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"

#: The top-level entry of a hyperparameters file with the settings rl-baselines3-zoo does not read.
PROJECT_SECTION = "ema-degradation"
#: The one ``vec_env_wrapper`` read (as ``reward_scale``/``reward_clip``), by the path the zoo imports.
SCALED_REWARD = "train.rl.wrappers.ScaledReward"
_WRAPPER_KEYS = {"scale": "reward_scale", "clip": "reward_clip"}

#: Zoo keys handled here rather than passed to the algorithm's constructor.
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "eval_env_kwargs",
            "noise_type", "noise_std", "reward_scale", "reward_clip", "frame_stack", "base", "residual_scale",
            "base_preview_steps", "common_episodes")
_NOT_HYPERPARAMS = ("self", "policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model")
_SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")  # delta_std: ARS
_NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")

#: Documented ranges (Stable-Baselines3's docstrings and the algorithms' papers):
#: (kind, low, high, low_inclusive) with kind "real" or "int"; None: unbounded.
RANGES: dict[str, tuple[str, float | None, float | None, bool]] = {
    "gamma": ("real", 0.0, 1.0, False),
    "gae_lambda": ("real", 0.0, 1.0, True),
    "tau": ("real", 0.0, 1.0, False),
    "learning_rate": ("real", 0.0, None, False),
    "clip_range": ("real", 0.0, None, False),
    "clip_range_vf": ("real", 0.0, None, False),
    "ent_coef": ("real", 0.0, None, True),
    "vf_coef": ("real", 0.0, None, True),
    "max_grad_norm": ("real", 0.0, None, False),
    "target_kl": ("real", 0.0, None, False),
    "target_policy_noise": ("real", 0.0, None, True),
    "target_noise_clip": ("real", 0.0, None, True),
    "noise_std": ("real", 0.0, None, False),
    "exploration_std": ("real", 0.0, None, False),
    "ridge": ("real", 0.0, None, True),
    "reward_scale": ("real", 0.0, None, False),
    "reward_clip": ("real", 0.0, None, False),
    "batch_size": ("int", 1, None, True),
    "n_steps": ("int", 1, None, True),
    "n_epochs": ("int", 1, None, True),
    "buffer_size": ("int", 1, None, True),
    "learning_starts": ("int", 0, None, True),
    "policy_delay": ("int", 1, None, True),
    "target_update_interval": ("int", 1, None, True),
    "n_envs": ("int", 1, None, True),
    "n_timesteps": ("int", 1, None, True),
    "frame_stack": ("int", 1, None, True),
    "stats_window_size": ("int", 1, None, True),
}


def load_hyperparams(algo: str, path: str | Path | None = None, env_id: str = ENV_ID) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` in the zoo-format YAML file of ``algo``: its entry merged
    with the file's :data:`PROJECT_SECTION` entry, and a ``vec_env_wrapper`` of
    :data:`SCALED_REWARD` read as ``reward_scale``/``reward_clip``.

    Raises:
        UsageError: the file cannot be read, is not YAML (or not text), has no mapping for
            ``env_id``, its ``ema-degradation`` entry is not a mapping or repeats a key of the
            ``env_id`` entry, its ``env_kwargs``/``eval_env_kwargs`` are not mappings, or its
            ``vec_env_wrapper`` is not :data:`SCALED_REWARD` (with ``scale``/``clip`` only).
    """
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    data = read_yaml(path, "hyperparameters file")
    if not isinstance(data, dict) or env_id not in data:
        keys = sorted(map(str, data)) if isinstance(data, dict) else []
        raise UsageError(f"{path} has no entry for {env_id!r} (keys: {keys})")
    hp = data[env_id] or {}
    if not isinstance(hp, dict):
        raise UsageError(f"{path}: the entry for {env_id!r} must be a mapping, got {type(hp).__name__}")
    own = data.get(PROJECT_SECTION) or {}
    if not isinstance(own, dict):
        raise UsageError(f"{path}: the entry {PROJECT_SECTION!r} must be a mapping of hyperparameters, got "
                         f"{type(own).__name__}")
    both = sorted(set(hp) & set(own))
    if both:
        raise UsageError(f"{path}: {both} given both under {env_id!r} and under {PROJECT_SECTION!r}; give each once")
    hp = {**hp, **own}
    if "vec_env_wrapper" in hp:  # its keys in its place (the order config.yml records)
        scaling = _scaled_reward(hp["vec_env_wrapper"], hp, f"{path}: vec_env_wrapper")
        hp = {k2: v2 for k, v in hp.items() for k2, v2 in (scaling.items() if k == "vec_env_wrapper" else [(k, v)])}
    for key in ("env_kwargs", "eval_env_kwargs"):
        if key in hp and hp[key] is not None and not isinstance(hp[key], dict):
            raise UsageError(f"{path}: {key} must be a mapping of env keyword arguments, got {hp[key]!r}")
    return dict(hp)


#: Keys of ``ema-degradation train`` that rl-baselines3-zoo does not read (:func:`zoo_file`).
PROJECT_KEYS = ("eval_env_kwargs", "common_episodes", "base", "residual_scale", "base_preview_steps")


def zoo_file(entry: dict[str, Any], env_id: str = ENV_ID) -> dict[str, Any]:
    """The content of a hyperparameters file for ``entry`` (resolved hyperparameters) that the zoo
    trains from as well: ``{env_id: the zoo's keys, PROJECT_SECTION: PROJECT_KEYS}``, with
    ``reward_scale``/``reward_clip`` written as the zoo's ``vec_env_wrapper`` of :data:`SCALED_REWARD`
    (:func:`load_hyperparams` reads it back to ``entry``)."""
    zoo: dict[str, Any] = {}
    for key, value in entry.items():
        if key in _WRAPPER_KEYS.values():
            if "vec_env_wrapper" not in zoo:
                kwargs = {k: entry[v] for k, v in _WRAPPER_KEYS.items() if entry.get(v) is not None}
                zoo["vec_env_wrapper"] = [{SCALED_REWARD: kwargs}]
        elif key not in PROJECT_KEYS:
            zoo[key] = value
    own = {k: entry[k] for k in PROJECT_KEYS if k in entry}
    return {env_id: zoo, **({PROJECT_SECTION: own} if own else {})}


def _scaled_reward(value: Any, hp: dict[str, Any], what: str) -> dict[str, Any]:
    """``{reward_scale, reward_clip}`` of a zoo ``vec_env_wrapper`` entry: :data:`SCALED_REWARD`, alone
    or as ``{SCALED_REWARD: {scale: s, clip: c}}``, or a list of that one entry (or nothing: null).

    Raises:
        UsageError: naming ``what``: another wrapper, other keywords, or ``reward_scale``/``reward_clip``
            given beside it.
    """
    items = value if isinstance(value, list) else ([] if value is None else [value])
    accepted = f"accepted: {SCALED_REWARD} with keywords scale and clip (e.g. '- {SCALED_REWARD}: {{scale: 0.01}}')"
    if len(items) > 1:
        raise UsageError(f"{what}: one wrapper is read, got {len(items)}; {accepted}")
    if not items:
        return {}
    item = items[0]
    name, kwargs = (next(iter(item.items())) if isinstance(item, dict) and len(item) == 1 else (item, {}))
    if name != SCALED_REWARD or not isinstance(kwargs, dict):
        raise UsageError(f"{what}: {item!r} is not read by ema-degradation train; {accepted}")
    bad = sorted(set(kwargs) - set(_WRAPPER_KEYS))
    if bad:
        raise UsageError(f"{what}: unknown keyword(s) {bad} of {SCALED_REWARD}; {accepted}")
    given = sorted(k for k in _WRAPPER_KEYS.values() if k in hp)
    if given:
        raise UsageError(f"{what}: {SCALED_REWARD} and {given} both set the reward scaling; give one")
    return {_WRAPPER_KEYS[k]: v for k, v in kwargs.items()}


def _constructor_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """The named parameters of ``cls``'s constructor; a subclass that passes ``**kwargs`` on
    has its own and its base classes' (first wins)."""
    params: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        own = inspect.signature(klass.__init__).parameters
        for name, p in own.items():
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                params.setdefault(name, p)
        if not any(p.kind == p.VAR_KEYWORD for p in own.values()):
            break
    return params


def accepted_hyperparams(algo: str) -> list[str]:
    """Keys accepted in the hyperparameters of ``algo``: its constructor's keywords and the zoo keys."""
    params = _constructor_parameters(algorithm_class(algo))
    keys = [k for k in params if k not in _NOT_HYPERPARAMS]
    zoo = [k for k in ZOO_KEYS if (algo in OFF_POLICY or not k.startswith("noise_"))
           and (algo in RESIDUAL or k not in ("base", "residual_scale", "base_preview_steps"))
           and (algo == "ars" or k != "common_episodes")]
    return sorted(set(keys) | set(zoo))


def algo_default(algo: str, key: str, fallback: Any = None) -> Any:
    """The algorithm constructor's default for ``key``; ``fallback`` when it has no such
    argument (ARS has no discount factor)."""
    param = _constructor_parameters(algorithm_class(algo)).get(key)
    return fallback if param is None else param.default


#: Activation classes of ``torch.nn`` a config string may name (``nn.X``, ``th.nn.X``, ``torch.nn.X``).
SAFE_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "SELU", "CELU", "Softplus",
                    "Mish", "Hardtanh", "Hardswish", "ReLU6", "Identity")
#: Optimiser classes of ``torch.optim`` a config string may name (``th.optim.X``, ``torch.optim.X``), and
#: Stable-Baselines3's ``RMSpropTFLike`` (written by rl-baselines3-zoo as a bare name).
SAFE_OPTIMIZERS = ("Adam", "AdamW", "SGD", "RMSprop", "Adagrad", "Adamax", "NAdam", "RAdam")
_ACCEPTED_TEXT = ("literals (numbers, strings, True/False/None, lists, tuples, {...} mappings), dict(...) with "
                  f"keyword arguments, and the names nn.<activation> (also th.nn./torch.nn.; one of "
                  f"{', '.join(SAFE_ACTIVATIONS)}), th.optim.<optimizer> (also torch.optim.; one of "
                  f"{', '.join(SAFE_OPTIMIZERS)}) and RMSpropTFLike")


def _safe_name(dotted: str) -> Any | None:
    """The object an allowed dotted name stands for (:data:`SAFE_ACTIVATIONS`,
    :data:`SAFE_OPTIMIZERS`), or ``None`` for any other name."""
    head, _, last = dotted.rpartition(".")
    if head in ("nn", "th.nn", "torch.nn") and last in SAFE_ACTIVATIONS:
        import torch

        return getattr(torch.nn, last)
    if head in ("th.optim", "torch.optim") and last in SAFE_OPTIMIZERS:
        import torch

        return getattr(torch.optim, last)
    if dotted == "RMSpropTFLike":
        from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

        return RMSpropTFLike
    return None


def _dotted(node: ast.expr) -> str | None:
    """``a.b.c`` for a chain of plain names and attributes, else ``None``."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        head = _dotted(node.value)
        return None if head is None else f"{head}.{node.attr}"
    return None


class _Refused(Exception):
    """A node of a config expression outside what :func:`_eval_expr` accepts."""

    def __init__(self, node: ast.AST, why: str = "") -> None:
        super().__init__(ast.unparse(node) if isinstance(node, ast.expr) else type(node).__name__)
        self.why = why


def _value(node: ast.expr) -> Any:
    """The value of one node of a config expression (:func:`_eval_expr`)."""
    if isinstance(node, ast.Constant) and not isinstance(node.value, (bytes, type(Ellipsis))):
        return node.value
    if (isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd))
            and isinstance(node.operand, ast.Constant) and isinstance(node.operand.value, (int, float))
            and not isinstance(node.operand.value, bool)):
        return -node.operand.value if isinstance(node.op, ast.USub) else node.operand.value
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_value(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise _Refused(node, "no ** unpacking")
        return {_key(k): _value(v) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.Call):
        return _call(node)
    dotted = _dotted(node)
    if dotted is not None:
        obj = _safe_name(dotted)
        if obj is not None:
            return obj
    raise _Refused(node)


def _key(node: ast.expr | None) -> Any:
    value = _value(node) if node is not None else None
    if not isinstance(value, (str, int, float, bool, type(None))):
        raise _Refused(node if node is not None else ast.Constant(None), "mapping keys must be literals")
    return value


def _call(node: ast.Call) -> Any:
    """``dict(k=v, ...)``; ``list(...)``/``tuple(...)`` of one literal (no other call)."""
    name = node.func.id if isinstance(node.func, ast.Name) else None
    if name == "dict" and not node.args and all(kw.arg is not None for kw in node.keywords):
        return {kw.arg: _value(kw.value) for kw in node.keywords}
    if name in ("list", "tuple") and len(node.args) <= 1 and not node.keywords:
        items = _value(node.args[0]) if node.args else []
        if isinstance(items, (list, tuple)):
            return list(items) if name == "list" else tuple(items)
    raise _Refused(node, "the only calls are dict(key=value, ...)")


def _show(text: str, limit: int = 120) -> str:
    """``text`` quoted for a message, cut at ``limit`` characters."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _eval_expr(text: str, what: str) -> Any:
    """The value of a config string such as ``dict(net_arch=[64, 64], activation_fn=nn.Tanh)``, read
    from its syntax tree: nothing in it runs as code (:data:`_ACCEPTED_TEXT` says what it may hold).

    Raises:
        UsageError: naming ``what``: the text is not Python syntax, or holds anything else (another
            name or attribute, a call other than ``dict``, an operator, a lambda, a subscript...).
    """
    try:
        return _value(ast.parse(text.strip(), mode="eval").body)
    except SyntaxError as exc:
        raise UsageError(f"{what}: cannot parse {_show(text)} ({exc.msg}); accepted: {_ACCEPTED_TEXT}") from None
    except ValueError as exc:  # e.g. a null byte
        raise UsageError(f"{what}: cannot parse {_show(text)} ({exc})") from None
    except _Refused as exc:
        why = f" ({exc.why})" if exc.why else ""
        raise UsageError(f"{what}: {_show(str(exc))} is not allowed{why}; accepted: {_ACCEPTED_TEXT}") from None
    except (RecursionError, MemoryError):
        raise UsageError(f"{what}: {_show(text, 40)} is nested too deeply") from None


def _check_layers(layers: Any, what: str) -> None:
    if not isinstance(layers, (list, tuple)) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in layers
    ):
        raise UsageError(f"{what} must be a list of positive layer widths, got {layers!r}")


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, str):
        value = _eval_expr(value, "policy_kwargs")
    if not isinstance(value, dict):
        raise UsageError(f"policy_kwargs must be a mapping or a 'dict(...)' string, got {value!r}")
    out = dict(value)
    if isinstance(out.get("activation_fn"), str):
        out["activation_fn"] = _eval_expr(out["activation_fn"], "policy_kwargs activation_fn")
    arch = out.get("net_arch")
    if isinstance(arch, dict):
        for k, layers in arch.items():
            _check_layers(layers, f"policy_kwargs net_arch[{k!r}]")
    elif arch is not None:
        _check_layers(arch, "policy_kwargs net_arch")
    return out


def _schedule(key: str, value: Any) -> Any:
    from stable_baselines3.common.utils import LinearSchedule

    if isinstance(value, str):
        try:
            if value.startswith("lin_"):
                return LinearSchedule(float(value[4:]), 0.0, 1.0)  # zoo: value · progress_remaining
            return float(value)
        except ValueError:
            raise UsageError(f"{key} must be a number or 'lin_<number>', got {value!r}") from None
    return value


def _in_range(key: str, value: Any, source: str) -> None:
    kind, lo, hi, lo_incl = RANGES[key]
    if kind == "int":
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) or (
            isinstance(value, float) and value.is_integer())
        what = "an integer"
    else:
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and bool(
            np.isfinite(value))
        what = "a finite number"
    if ok:
        v = float(value)
        ok = (lo is None or (v >= lo if lo_incl else v > lo)) and (hi is None or v <= hi)
    if not ok:
        low = "" if lo is None else ("[" if lo_incl else "(") + f"{lo:g}"
        high = "∞)" if hi is None else f"{hi:g}]"
        raise UsageError(f"{source}: {key} must be {what} in {low}, {high}, got {value!r}")


def _auto_ent_coef(value: str, source: str) -> None:
    """``"auto"`` or ``"auto_<initial value>"`` with a positive finite initial value (SAC's
    automatic entropy coefficient).

    Raises:
        UsageError: naming ``source`` and ``ent_coef``.
    """
    ok = value == "auto"
    if value.startswith("auto_"):
        try:
            initial = float(value[5:])
            ok = bool(np.isfinite(initial)) and initial > 0
        except ValueError:
            ok = False
    if not ok:
        raise UsageError(f"{source}: ent_coef must be a number >= 0, 'auto' or 'auto_<positive number>' "
                         f"(e.g. auto_0.1), got {value!r}")


def check_hyperparams(algo: str, hp: dict[str, Any], source: str) -> None:
    """Keys known to ``algo`` and values in their documented ranges (:data:`RANGES`); schedules
    (``lin_<x>``) are checked at their initial value; ``ent_coef`` may be ``"auto"``/``"auto_<x>"``,
    ``gradient_steps`` an integer ≥ 1 or −1, ``train_freq`` an integer ≥ 1 or ``[n, "step"|"episode"]``.

    Raises:
        UsageError: naming ``source`` and the key.
    """
    accepted = accepted_hyperparams(algo)
    bad = sorted(set(hp) - set(accepted))
    if bad:
        raise UsageError(f"{source}: unknown hyperparameter(s) {bad} for {algo}; accepted: {accepted}")
    for key, value in hp.items():
        if key in ("env_kwargs", "eval_env_kwargs"):
            if value is not None and not isinstance(value, dict):
                raise UsageError(f"{source}: {key} must be a mapping of env keyword arguments, got {value!r}")
            continue
        if key in _SCHEDULE_KEYS and isinstance(value, str) and value.startswith("lin_"):
            try:
                value = float(value[4:])
            except ValueError:
                raise UsageError(f"{source}: {key} must be a number or 'lin_<number>', got {value!r}") from None
        if key == "ent_coef" and isinstance(value, str):
            _auto_ent_coef(value, source)
            continue
        if key == "gradient_steps":
            if not (isinstance(value, int) and not isinstance(value, bool) and (value >= 1 or value == -1)):
                raise UsageError(f"{source}: gradient_steps must be an integer >= 1 or -1, got {value!r}")
            continue
        if key == "train_freq":
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 1
            if isinstance(value, (list, tuple)) and len(value) == 2:
                ok = isinstance(value[0], int) and value[0] >= 1 and value[1] in ("step", "episode")
            if not ok:
                raise UsageError(f"{source}: train_freq must be an integer >= 1 or [n, 'step'|'episode'], got {value!r}")
            continue
        if key in ("base", "residual_scale", "base_preview_steps"):
            from .residual import ResidualSettings

            try:
                ResidualSettings.from_hyperparams({key: value})  # each key alone (the default base for base_preview_steps)
            except ValueError as exc:
                raise UsageError(f"{source}: {exc}") from None
            continue
        if key == "q1_nodes":
            from .gain_schedule import check_nodes

            try:
                check_nodes(value)
            except ValueError as exc:
                raise UsageError(f"{source}: {exc}") from None
            continue
        if key == "common_episodes":
            try:
                boolean(key, value)
            except ValueError as exc:
                raise UsageError(f"{source}: {exc}") from None
            continue
        if key in RANGES:
            _in_range(key, value, source)
    if algo == "ppo":
        n_steps, batch = hp.get("n_steps"), hp.get("batch_size")
        n_envs = hp.get("n_envs", 1)
        if isinstance(n_steps, int) and isinstance(batch, int) and isinstance(n_envs, int) and batch > n_steps * n_envs:
            raise UsageError(f"{source}: batch_size ({batch}) must be <= n_steps × n_envs ({n_steps} × {n_envs})")


def check_candidate_rows(algo: str, n_envs: int, hp: dict[str, Any], source: str) -> None:
    """For ``ars`` (:class:`~train.rl.batched_ars.BatchedARS`): ``n_envs`` must be 1
    (candidates one after the other) or ``2 · n_delta`` (one row per candidate); ``hp`` is the
    merged hyperparameters of a run. Other algorithms: nothing to check.

    Raises:
        UsageError: naming ``source``, ``n_envs`` and ``n_delta``.
    """
    if algo != "ars":
        return
    n_delta = hp.get("n_delta", algo_default(algo, "n_delta", 8))
    if n_envs not in (1, 2 * n_delta):
        raise UsageError(f"{source}: n_envs must be 1 (candidates one after the other) or 2 × n_delta = "
                         f"{2 * n_delta} (one row per candidate) for {algo}, got {n_envs}")


def normalize_kwargs(algo: str, hp: dict[str, Any]) -> dict[str, Any]:
    """VecNormalize keywords from the ``normalize`` entry (bool, ``"dict(...)"`` or a mapping)."""
    value = hp.get("normalize", True)
    if isinstance(value, str):
        value = _eval_expr(value, "normalize")
    if isinstance(value, bool):
        value = {"norm_obs": value, "norm_reward": value}
    if not isinstance(value, dict):
        raise UsageError(f"normalize must be true/false, a mapping or a 'dict(...)' string, got {value!r}")
    bad = sorted(set(value) - set(_NORMALIZE_KEYS))
    if bad:
        raise UsageError(f"normalize: unknown key(s) {bad}; accepted: {list(_NORMALIZE_KEYS)}")
    out = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "clip_reward": 10.0,
           "gamma": float(hp.get("gamma", algo_default(algo, "gamma", 0.99))), "epsilon": 1e-8}
    out.update(value)
    for key in ("clip_obs", "clip_reward", "epsilon"):
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            raise UsageError(f"normalize: {key} must be a positive number, got {v!r}")
    for key in ("norm_obs", "norm_reward"):
        if not isinstance(out[key], bool):
            raise UsageError(f"normalize: {key} must be true or false, got {out[key]!r}")
    return out


def algo_kwargs(algo: str, hp: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(policy, constructor kwargs)`` from resolved hyperparameters (schedules, policy_kwargs,
    action noise built here)."""
    kwargs: dict[str, Any] = {}
    for key, value in hp.items():
        if key in ZOO_KEYS:
            continue
        if key in _SCHEDULE_KEYS:
            kwargs[key] = _schedule(key, value)
        elif key == "policy_kwargs":
            kwargs[key] = _policy_kwargs(value)
        elif key == "train_freq" and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    noise_type = hp.get("noise_type")
    if noise_type is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hp.get("noise_std", 0.1))
        if noise_type == "normal":
            kwargs["action_noise"] = NormalActionNoise(np.zeros(1), std * np.ones(1))
        elif noise_type == "ornstein-uhlenbeck":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(1), std * np.ones(1))
        else:
            raise UsageError(f"noise_type must be 'normal' or 'ornstein-uhlenbeck', got {noise_type!r}")
    return str(hp.get("policy", "MlpPolicy")), kwargs


def reward_scaling(scale: Any, clip: Any) -> tuple[float, float | None]:
    """``(scale, clip)`` of the training reward (defaults 1 and no clipping)."""
    def ok(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0

    if (scale is not None and not ok(scale)) or (clip is not None and not ok(clip)):
        raise UsageError(f"reward_scale and reward_clip must be positive numbers, got {scale!r} and {clip!r}")
    return (1.0 if scale is None else float(scale)), (None if clip is None else float(clip))
