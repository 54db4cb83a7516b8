"""``igoal.load_run`` on run and experiment folders, and how ``load_run`` and
``load_sweep`` say which table type they return (pandas or lists of dicts)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from conftest import tiny_config

import igoal

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    igoal.train(tiny_config(), out=out)
    return out


def test_load_run_reads_a_tiny_run(run_folder):
    run = igoal.load_run(run_folder, pandas=False)
    assert run.kind == "run" and run.status == "complete" and run.complete
    assert run.folder == run_folder.resolve()
    assert run.variants == {}
    # config.toml, parsed: the resolved config the run trained with.
    assert run.config["seeds"] == 2 and run.config["steps"] == 3000
    assert run.config["env"] == "digitflip:4,2"
    assert run.config_toml == (run_folder / "config.toml").read_text()
    # summary.json as it is.
    assert run.summary == json.loads((run_folder / "summary.json").read_text())
    assert run.median_final_success == run.summary["median_final_success"]
    # seeds.csv: a row per seed and evaluation, numbers parsed (NaN where undefined).
    with (run_folder / "seeds.csv").open() as file:
        raw = list(csv.DictReader(file))
    assert len(run.seeds) == len(raw) == 2 * 3
    assert {row["seed"] for row in run.seeds} == {0, 1}
    assert sorted({row["step"] for row in run.seeds}) == [1000, 2000, 3000]
    for row, text in zip(run.seeds, raw):
        assert set(row) == set(text)
        for key, value in text.items():
            if math.isnan(float(value)):
                assert math.isnan(row[key])
            else:
                assert row[key] == float(value)
                assert isinstance(row[key], int) == (key in ("seed", "step"))
    finals = sorted(row["success_rate"] for row in run.seeds if row["step"] == 3000)
    assert sorted(run.summary["final_success"]) == finals
    assert [row["episode"] for row in run.success] == [1000, 2000, 3000]


def test_load_run_with_pandas(run_folder):
    pd = pytest.importorskip("pandas", reason="pandas is not installed (pip install 'igoal[pandas]')")
    run = igoal.load_run(run_folder)
    assert isinstance(run.seeds, pd.DataFrame) and isinstance(run.success, pd.DataFrame)
    assert list(run.seeds.columns[:2]) == ["seed", "step"]
    assert run.seeds.groupby("seed")["step"].max().to_dict() == {0: 3000, 1: 3000}
    assert list(run.success.columns) == ["episode", "median", "lq", "uq"]


def test_a_run_that_did_not_finish_reads_with_its_status(run_folder, tmp_path):
    folder = tmp_path / "stopped"
    folder.mkdir()
    (folder / "config.toml").write_text((run_folder / "config.toml").read_text())
    (folder / "status").write_text("running\n")
    run = igoal.load_run(folder, pandas=False)
    assert run.status == "running" and not run.complete
    assert run.summary is None and run.median_final_success is None
    assert run.seeds == [] and run.success == []


def test_load_run_reads_a_committed_experiment():
    """results/ keeps an experiment's experiment.toml, success.csv and summary.json (not its
    variant folders): the variants' numbers come from the summary."""
    folder = REPO / "results" / "2026-12-14-eher-easy"
    run = igoal.load_run(folder, pandas=False)
    assert run.kind == "experiment" and run.status == "complete"
    assert [v["name"] for v in run.config["variants"]] == ["HER", "EHER (mu = 0.5)", "CHER-RND (mu = 0.5)"]
    assert run.variants == {}
    assert [v["median_final_success"] for v in run.summary["variants"]][0] == 0.9775
    assert {row["variant"] for row in run.success} == {"her", "eher-mu-0-5", "cher-rnd-mu-0-5"}
    assert run.seeds == []


def _binary() -> str:
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    return binary


def test_load_run_reads_an_experiment_the_cli_wrote(tmp_path):
    binary = _binary()
    config = tiny_config(steps=1000, seeds=2)
    config["eval"].update(interval=500)
    text = igoal.config_toml(config)
    text += '\n[[variants]]\nname = "HER"\nalgo = "her"\n'
    text += '\n[[variants]]\nname = "EHER (mu = 0.5)"\nalgo = "eher"\ndqn.relabel.mu = 0.5\n'
    file = tmp_path / "experiment.toml"
    file.write_text(text)
    out = tmp_path / "out"
    subprocess.run(
        [binary, "train", "--config", str(file), "--out", str(out)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    run = igoal.load_run(out, pandas=False)
    assert run.kind == "experiment" and run.complete
    assert list(run.variants) == ["her", "eher-mu-0-5"]
    for name, variant in run.variants.items():
        assert variant.kind == "run" and variant.complete
        assert variant.folder == (out / name).resolve()
        assert len(variant.seeds) == 2 * 2
    assert run.variants["eher-mu-0-5"].config["algo"] == "eher"
    # The experiment's seeds table: every variant's rows, with the variant first.
    assert len(run.seeds) == 2 * 2 * 2
    assert list(run.seeds[0])[0] == "variant"
    assert [row["variant"] for row in run.seeds].count("her") == 4
    medians = {v["name"]: v["median_final_success"] for v in run.summary["variants"]}
    for name, folder in [("HER", "her"), ("EHER (mu = 0.5)", "eher-mu-0-5")]:
        assert medians[name] == run.variants[folder].median_final_success


def test_load_run_errors_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        igoal.load_run(tmp_path / "nope")
    with pytest.raises(ValueError, match="holds no run"):
        igoal.load_run(tmp_path, pandas=False)
    (tmp_path / "sweep.sqlite").write_bytes(b"")
    with pytest.raises(ValueError, match="igoal.load_sweep"):
        igoal.load_run(tmp_path, pandas=False)


def _without_pandas(code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter where ``import pandas`` fails."""
    prelude = "import sys; sys.modules['pandas'] = None\n"
    return subprocess.run(
        [sys.executable, "-W", "always", "-c", prelude + code],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_without_pandas_the_default_warns_and_true_fails(run_folder):
    result = _without_pandas(
        f"import igoal\nrun = igoal.load_run({str(run_folder)!r})\n"
        "assert isinstance(run.seeds, list)\n"
    )
    assert result.returncode == 0, result.stderr
    assert "pandas is not installed, so load_run returns lists of dicts" in result.stderr
    assert "pip install 'igoal[pandas]'" in result.stderr
    quiet = _without_pandas(f"import igoal\nigoal.load_run({str(run_folder)!r}, pandas=False)\n")
    assert quiet.returncode == 0 and "pandas" not in quiet.stderr, quiet.stderr
    strict = _without_pandas(f"import igoal\nigoal.load_run({str(run_folder)!r}, pandas=True)\n")
    assert strict.returncode != 0
    assert "load_run(pandas=True) needs pandas, which is not installed" in strict.stderr


def test_load_sweep_says_so_too(tmp_path):
    # The same rule in load_sweep (a store with only its schema is enough).
    import sqlite3

    schema = (REPO / "src" / "sweep" / "schema.sql").read_text()
    with sqlite3.connect(tmp_path / "sweep.sqlite") as conn:
        conn.executescript(schema)
        conn.execute("PRAGMA user_version = 1")
    result = _without_pandas(f"import igoal\nprint(igoal.load_sweep({str(tmp_path)!r}))\n")
    assert result.returncode == 0, result.stderr
    assert "so load_sweep returns lists of dicts" in result.stderr
    strict = _without_pandas(f"import igoal\nigoal.load_sweep({str(tmp_path)!r}, pandas=True)\n")
    assert "load_sweep(pandas=True) needs pandas" in strict.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert igoal.load_sweep(tmp_path, pandas=False) == ([], [])
