"""No value of a hyperparameters file runs as code: ``policy_kwargs``/``normalize`` strings are read
from their syntax tree (literals, ``dict(...)`` and allow-listed torch names), every string the
rl-baselines3-zoo writes still reads as Python's ``eval`` would read it, and anything else is
refused naming the key, before any folder is made, through ``train``, ``sweep`` and ``tune``."""

from __future__ import annotations

import glob
import os

import pytest
import torch
import yaml

from train.cli import main
from train.errors import UsageError
from train.rl.hyperparams import HYPERPARAMS_DIR, algo_kwargs, normalize_kwargs
from train.rl.search_space import SEARCH_SPACES

ENV = "EMADegradation-v0"


def _exploit(target) -> str:
    return (f"dict(net_arch=[8,8], activation_fn=torch.os.system('echo PWNED > {target}') and None "
            "or nn.Tanh)")


def _write_hp(path, **entry) -> None:
    path.write_text(yaml.safe_dump({ENV: entry}))


def _one_error_line(err: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], err


def test_train_refuses_the_exploit_before_anything(tmp_path, capsys):
    hp = tmp_path / "evil.yml"
    _write_hp(hp, policy_kwargs=_exploit(tmp_path / "PWNED"), n_timesteps=64)
    out = tmp_path / "run"
    code = main(["train", "--algo", "sac", "--hyperparams-file", str(hp), "-n", "64", "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "ema-degradation train: error:", "policy_kwargs", "torch.os.system", "is not allowed",
                    "Tanh")
    assert not (tmp_path / "PWNED").exists()
    assert not out.exists()


def test_train_refuses_code_in_normalize_and_in_the_command_line(tmp_path, capsys):
    hp = tmp_path / "evil.yml"
    _write_hp(hp, normalize=f"dict(norm_obs=torch.os.system('touch {tmp_path / 'PWNED'}'))")
    code = main(["train", "--algo", "sac", "--hyperparams-file", str(hp), "-n", "64", "-o", str(tmp_path / "r")])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "normalize", "is not allowed")
    code = main(["train", "--algo", "sac", "-n", "64", "-o", str(tmp_path / "r"), "--hyperparams",
                 f"policy_kwargs:{_exploit(tmp_path / 'PWNED')}"])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "policy_kwargs", "is not allowed")
    assert not (tmp_path / "PWNED").exists() and not (tmp_path / "r").exists()


def test_sweep_and_tune_files_reach_the_safe_reader(tmp_path, capsys):
    pytest.importorskip("optuna")
    folder = tmp_path / "hp"
    folder.mkdir()
    _write_hp(folder / "sac.yml", policy_kwargs=_exploit(tmp_path / "PWNED"))
    code = main(["sweep", "--algo", "sac", "--hyperparams-dir", str(folder), "-n", "64", "-o", str(tmp_path / "s"),
                 "--no-report"])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "ema-degradation sweep: error:", "policy_kwargs", "is not allowed")
    code = main(["tune", "--algo", "sac", "--hyperparams-file", str(folder / "sac.yml"), "--trials", "1",
                 "-n", "64", "-o", str(tmp_path / "t")])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "ema-degradation tune: error:", "policy_kwargs", "is not allowed")
    # a shared best.yml is an ordinary hyperparameters file: the same reader
    code = main(["train", "--algo", "sac", "--hyperparams-file", str(folder / "sac.yml"), "-n", "64",
                 "-o", str(tmp_path / "r")])
    _, err = capsys.readouterr()
    assert code == 2
    _one_error_line(err, "ema-degradation train: error:", "policy_kwargs", "is not allowed")
    assert not any((tmp_path / n).exists() for n in ("PWNED", "s", "t", "r"))


@pytest.mark.parametrize("text", [
    "torch.os.system",
    "torch.os.system('true')",
    "nn.Tanh.__class__",
    "nn.__dict__",
    "__import__('os')",
    "dict(a=open('x'))",
    "nn.Tanh()",
    "list(map(str, [1]))",
    "lambda: 1",
    "[x for x in [1]]",
    "{'a': 1}['a']",
    "(1, 2)[0]",
    "dict(**{'a': 1})",
    "1 + 1",
    "nn.Tanh if True else nn.ReLU",
    "nn.Module",
    "th.load",
    "getattr",
])
def test_anything_but_literals_dict_and_allowed_names_is_refused(text):
    with pytest.raises(UsageError, match=r"^policy_kwargs: .* is not allowed"):
        algo_kwargs("sac", {"policy_kwargs": text})
    with pytest.raises(UsageError, match=r"^normalize: .* is not allowed"):
        normalize_kwargs("sac", {"normalize": text})


def test_syntax_errors_name_the_key():
    with pytest.raises(UsageError, match=r"^policy_kwargs: cannot parse 'dict\(net_arch=\[64\]'"):
        algo_kwargs("sac", {"policy_kwargs": "dict(net_arch=[64]"})
    with pytest.raises(UsageError, match=r"^policy_kwargs activation_fn: .* is not allowed"):
        algo_kwargs("sac", {"policy_kwargs": {"activation_fn": "torch.os.system"}})


def _zoo_strings() -> list[tuple[str, str]]:
    """Every ``policy_kwargs``/``normalize`` string of rl-baselines3-zoo's own hyperparameter files,
    of this project's files and of its search spaces."""
    found: set[tuple[str, str]] = set()
    files = glob.glob(str(HYPERPARAMS_DIR / "*.yml"))
    try:
        import rl_zoo3

        files += glob.glob(os.path.join(os.path.dirname(rl_zoo3.__file__), "hyperparams", "*.yml"))
    except ImportError:
        pass
    for f in files:
        with open(f, encoding="utf-8") as fh:
            data = yaml.safe_load(fh) or {}
        for entry in data.values():
            for key in ("policy_kwargs", "normalize"):
                if isinstance(entry, dict) and isinstance(entry.get(key), str):
                    found.add((key, entry[key]))
    for space in SEARCH_SPACES.values():
        kind, choices = space.get("policy_kwargs", (None, []))
        found.update(("policy_kwargs", c) for c in choices if kind == "cat")
    return sorted(found)


def test_every_zoo_string_reads_as_python_would():
    from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

    strings = _zoo_strings()
    try:
        import rl_zoo3  # noqa: F401
    except ImportError:
        assert len(strings) >= 5
    else:
        assert len(strings) >= 30  # rl_zoo3 2.x ships 37 distinct ones
    assert any("nn.ReLU" in s for _, s in strings) or not strings
    scope = {"__builtins__": {}, "dict": dict, "nn": torch.nn, "th": torch, "RMSpropTFLike": RMSpropTFLike}
    for key, text in strings:
        expected = eval(text, scope)  # noqa: S307 - the independent reading, on the allow-listed strings only
        if key == "policy_kwargs":
            got = algo_kwargs("sac", {"policy_kwargs": text})[1]["policy_kwargs"]
        else:
            got = {k: v for k, v in normalize_kwargs("sac", {"normalize": text}).items() if k in expected}
        assert got == expected, text


@pytest.mark.parametrize(("text", "expected"), [
    ("dict(activation_fn=th.nn.ELU, optimizer_class=th.optim.AdamW, optimizer_kwargs=dict(eps=-1e-5))",
     {"activation_fn": torch.nn.ELU, "optimizer_class": torch.optim.AdamW, "optimizer_kwargs": {"eps": -1e-5}}),
    ("{'net_arch': (64, 64), 'activation_fn': torch.nn.SiLU, 'x': None, 'squash_output': False}",
     {"net_arch": (64, 64), "activation_fn": torch.nn.SiLU, "x": None, "squash_output": False}),
    ("dict(optimizer_class=torch.optim.SGD, log_std_init=+0.5, net_arch=dict(pi=[8], qf=[8]))",
     {"optimizer_class": torch.optim.SGD, "log_std_init": 0.5, "net_arch": {"pi": [8], "qf": [8]}}),
])
def test_allowed_forms(text, expected):
    assert algo_kwargs("sac", {"policy_kwargs": text})[1]["policy_kwargs"] == expected
