"""``tune`` writes only into a new or empty folder or one of its own study: a folder of another
study (another algorithm, another ``--study-name``, other settings) or of unrelated files is
refused before anything in it changes; the same study is continued."""

from __future__ import annotations

import hashlib
import json

import pytest

from train.cli import main

optuna = pytest.importorskip("optuna")

TASK = ["-n", "512", "--env-kwargs", "episode_steps:40"]


def _snapshot(folder) -> dict[str, str]:
    """Every file under ``folder`` (relative path → sha256), to compare before and after."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _study_folder(out, algo: str, study_name: str | None = None, **spec_kw):
    """A folder as ``tune --algo algo -n 512 --env-kwargs episode_steps:40`` leaves it after one
    trial (failed, so that no run folder is needed): the journal with the study and its settings,
    tune.json, best.yml and a trial folder."""
    from train.tune import TuneSpec, _settings, _storage

    out.mkdir()
    spec = TuneSpec(algo=algo, trials=1, timesteps=512, env_kwargs={"episode_steps": 40}, study_name=study_name,
                    **spec_kw)
    study = optuna.create_study(study_name=spec.name, storage=_storage(out), direction="minimize")
    study.set_user_attr("settings", _settings(spec))
    study.add_trial(optuna.trial.create_trial(state=optuna.trial.TrialState.FAIL))
    (out / "tune.json").write_text(json.dumps({"spec": spec.as_dict()}))
    (out / "best.yml").write_text("# the best of another study\n")
    (out / "trials" / "trial_0").mkdir(parents=True)
    (out / "trials" / "trial_0" / "config.yml").write_text("algo: " + algo + "\n")
    return out


@pytest.mark.parametrize(("args", "says"), [
    (["--algo", "ppo"], "holds the tune study 'sac' (--algo sac), not 'ppo'"),
    (["--algo", "sac", "--study-name", "other"], "not 'other'"),
    (["--algo", "sac", "--seed", "3"], "seed differ"),
    (["--algo", "sac", "--sampler", "random"], "sampler differ"),
    (["--algo", "sac", "-n", "1024"], "timesteps differ"),
])
def test_a_folder_of_another_study_is_left_as_it_was(tmp_path, capsys, args, says):
    out = _study_folder(tmp_path / "t", "sac")
    before = _snapshot(out)
    cmd = ["tune", *TASK, "--trials", "1", "-o", str(out), *args]
    if "-n" in args:
        cmd = ["tune", "--env-kwargs", "episode_steps:40", "--trials", "1", "-o", str(out), *args]
    code = main(cmd)
    _, err = capsys.readouterr()
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ema-degradation tune: error: --out:") and says in lines[0], err
    assert _snapshot(out) == before
    assert sorted(p.name for p in out.iterdir()) == ["best.yml", "study.journal", "trials", "tune.json"]


def test_a_folder_of_other_files_is_refused(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "thesis.tex").write_text("x")
    code = main(["tune", "--algo", "sac", *TASK, "--trials", "1", "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and "holds no tune study" in err and "--out" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    code = main(["tune", "--algo", "sac", *TASK, "--trials", "1", "-o", str(out / "thesis.tex")])
    _, err = capsys.readouterr()
    assert code == 2 and "exists and is not a folder" in err, err


def test_the_same_study_is_continued(tmp_path, capsys):
    """The study of the same settings: nothing left to run at ``--trials 1`` (its one trial
    counts), so no Ray starts; tune.json is rewritten from the study, the trial folder is kept."""
    out = _study_folder(tmp_path / "t", "sac")
    code = main(["tune", "--algo", "sac", *TASK, "--trials", "1", "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "(0 to run)" in captured.out
    rec = json.loads((out / "tune.json").read_text())
    assert rec["counts"]["FAIL"] == 1 and rec["spec"]["algo"] == "sac"
    assert (out / "trials" / "trial_0" / "config.yml").read_text() == "algo: sac\n"


def test_an_empty_folder_is_accepted_and_the_check_writes_nothing(tmp_path):
    from train.tune import TuneSpec, check_tune_folder

    out = tmp_path / "empty"
    out.mkdir()
    check_tune_folder(TuneSpec(algo="sac"), out)
    (out / ".lock").write_text("")
    check_tune_folder(TuneSpec(algo="sac"), out)
    assert [p.name for p in out.iterdir()] == [".lock"]
