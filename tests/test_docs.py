"""The documentation's tables against the committed outputs, and the project's version.

``docs/build.py --check`` must pass on the committed tree (a changed result with a stale page
fails the suite) and must fail, naming the block, when a committed result changes.
"""

from __future__ import annotations

import csv
import importlib.util
import shutil
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parent.parent


def _build():
    spec = importlib.util.spec_from_file_location("docs_build", ROOT / "docs" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_docs_match_committed_outputs(capsys):
    code = _build().main(["--check", "--root", str(ROOT)])
    err = capsys.readouterr().err
    assert code == 0, err


def test_every_marker_names_a_generator():
    build = _build()
    names = [m.group("name") for page in build.pages(ROOT) for m in build.MARKER.finditer(page.read_text())]
    assert "compare-linear-j" in names  # the README's excerpt of compare's output
    assert set(names) <= set(build.BLOCKS)


def _copy(tmp_path: Path) -> Path:
    """The README and the committed outputs its blocks read, in ``tmp_path``."""
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    for rel in ("docs/results/compare_linear/summary.csv", "docs/results/pareto_ageing_abs/pareto_ageing.json"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    return tmp_path


def test_check_fails_naming_the_block_when_a_result_changes(tmp_path, capsys):
    build = _build()
    root = _copy(tmp_path)
    assert build.main(["--check", "--root", str(root)]) == 0, capsys.readouterr().err
    summary = root / "docs/results/compare_linear/summary.csv"
    with summary.open(newline="") as f:
        rows = list(csv.DictReader(f))
    row = next(r for r in rows if r["policy"] == "paper" and r["scenario"] == "heldout")
    old = float(row["J_ratio"])
    row["J_ratio"] = repr(old * 1.01)
    with summary.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    capsys.readouterr()
    assert build.main(["--check", "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert "README.md: block compare-linear-j" in err
    assert (root / "README.md").read_text() == (ROOT / "README.md").read_text()  # --check writes nothing

    assert build.main(["--root", str(root)]) == 0  # rewriting brings the page up to date
    assert f"{old * 1.01:.4g}" in (root / "README.md").read_text()
    assert build.main(["--check", "--root", str(root)]) == 0


def test_check_names_a_block_whose_results_file_is_missing(tmp_path, capsys):
    build = _build()
    root = _copy(tmp_path)
    (root / "docs/results/compare_linear/summary.csv").unlink()
    assert build.main(["--check", "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert "block compare-linear-j" in err and "summary.csv" in err


def test_version_is_the_pyproject_version(capsys):
    from train.cli import main

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"ema-degradation {version}"


def test_results_provenance_records_the_version():
    from train.provenance import versions

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert versions()["ema-degradation"] == version


def _copy_files(tmp_path: Path, *rels: str) -> Path:
    for rel in rels:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    return tmp_path


def test_benchmark_tables_follow_the_committed_bench_report(tmp_path, capsys):
    """optimum.md's MPC table is the committed ``bench mpc --json`` report: a changed step time makes
    ``--check`` name the block, and rewriting puts the new value in the page."""
    import json

    build = _build()
    root = _copy_files(tmp_path, "docs/optimum.md", "docs/results/bench/mpc.json", "docs/results/bench/optimal.json",
                       "docs/results/bench/ageing.json", "docs/results/pareto_ageing_linear/pareto_ageing.json",
                       "docs/results/pareto_ageing_abs/pareto_ageing.json")
    assert build.main(["--check", "--root", str(root)]) == 0, capsys.readouterr().err
    report = root / "docs/results/bench/mpc.json"
    rec = json.loads(report.read_text())
    rec["mpc"]["ratios"]["step_ms_median"] = 0.0456789
    report.write_text(json.dumps(rec))
    capsys.readouterr()
    assert build.main(["--check", "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert "docs/optimum.md: block bench-mpc differs" in err and "bench-mpc-goals differs" in err
    assert build.main(["--root", str(root)]) == 0
    assert "| MPC step, median (ms, wall) | 0.04568 | ≤ 0.1 | met |" in (root / "docs/optimum.md").read_text()


def test_every_committed_bench_report_is_in_a_page():
    """A ``bench --json`` report committed under docs/results/bench/ is shown by some page's block
    (``bench-<name>`` or ``bench-<name>-…``)."""
    build = _build()
    names = {m.group("name") for page in build.pages(ROOT) for m in build.MARKER.finditer(page.read_text())}
    for report in sorted((ROOT / "docs/results/bench").glob("*.json")):
        assert any(n == f"bench-{report.stem}" or n.startswith(f"bench-{report.stem}-") for n in names), report.name


def test_shipped_agents_table_follows_their_files(tmp_path, capsys):
    """train/pretrained/README.md's table is read from each folder's config.yml and best.json."""
    import json

    build = _build()
    rels = ["train/pretrained/README.md"] + [f"train/pretrained/{d.name}/{f}" for d in (ROOT / "train/pretrained").iterdir()
                                             if d.is_dir() for f in ("config.yml", "best.json")]
    root = _copy_files(tmp_path, *rels)
    assert build.main(["--check", "--root", str(root)]) == 0, capsys.readouterr().err
    best = root / "train/pretrained/sac/best.json"
    rec = json.loads(best.read_text())
    assert "| `sac` | sac |" in (root / "train/pretrained/README.md").read_text()
    rec["J_mean"] = 123456.0
    best.write_text(json.dumps(rec))
    capsys.readouterr()
    assert build.main(["--check", "--root", str(root)]) == 1
    assert "train/pretrained/README.md: block pretrained-agents differs" in capsys.readouterr().err
    assert build.main(["--root", str(root)]) == 0
    row = next(line for line in (root / "train/pretrained/README.md").read_text().splitlines()
               if line.startswith("| `sac` |"))
    assert "| 123,456 |" in row
