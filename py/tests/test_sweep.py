"""igoal.load_sweep: reading the SQLite store of ``igoal sweep``.

One test builds a store with the repository's schema (``src/sweep/schema.sql``, the file
the Rust side creates its stores from) and rows written the way the Rust side writes
them; the other runs a real sweep with the CLI binary named by ``IGOAL_BIN`` (set by
``scripts/test.sh`` after the Rust tests built it) and is skipped without one.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import subprocess
from pathlib import Path

import pytest

import igoal

SCHEMA = Path(__file__).resolve().parents[2] / "src" / "sweep" / "schema.sql"


def _make_store(folder: Path) -> Path:
    if not SCHEMA.is_file():
        pytest.skip(f"{SCHEMA} not found: these tests run from an igoal checkout")
    store = folder / "sweep.sqlite"
    conn = sqlite3.connect(store)
    conn.executescript(SCHEMA.read_text())
    conn.execute("PRAGMA user_version = 1")
    conn.execute(
        "INSERT INTO sweep VALUES (1, 'sweep.toml', 'base = \"her-easy-4-2\"', 'ab12', 0.0, '0.1.0')"
    )
    conn.executemany(
        "INSERT INTO trials (id, config, overrides, status, attempts, started, finished, "
        "seconds, folder, median_final_success) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        [
            (0, "steps = 600\n", json.dumps({"dqn.learning_rate": 0.0005}), "done", 1, 10.0,
             12.5, 2.5, "trials/0", 0.75),
            (1, "steps = 600\n", json.dumps({"dqn.learning_rate": 0.002}), "pending", 0, None,
             None, None, "trials/1", None),
        ],
    )
    conn.executemany(
        "INSERT INTO evals VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
        [
            (0, 0, 200, 0.5, None, None, None, None, 0.0),
            (0, 0, 400, 0.75, 3.5, 0.25, 0.5, 0.5, 0.0),
            (0, 1, 200, 0.25, 4.0, None, None, None, 0.0),
        ],
    )
    conn.commit()
    conn.close()
    return store


def test_load_sweep_reads_trials_and_evaluations(tmp_path):
    _make_store(tmp_path)
    trials, evals = igoal.load_sweep(tmp_path, pandas=False)
    assert [t["id"] for t in trials] == [0, 1]
    assert [t["status"] for t in trials] == ["done", "pending"]
    assert trials[0]["overrides"] == {"dqn.learning_rate": 0.0005}
    assert trials[0]["dqn.learning_rate"] == 0.0005
    assert trials[0]["median_final_success"] == 0.75
    assert trials[1]["median_final_success"] is None
    assert trials[0]["folder"] == str((tmp_path / "trials" / "0").resolve())
    assert [(e["trial"], e["seed"], e["step"]) for e in evals] == [(0, 0, 200), (0, 0, 400), (0, 1, 200)]
    assert math.isnan(evals[0]["mean_success_length"])
    assert evals[1]["mean_td_error"] == 0.25
    # The store file itself is accepted too.
    assert igoal.load_sweep(tmp_path / "sweep.sqlite", pandas=False).trials == trials


def test_load_sweep_gives_dataframes_with_pandas(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas is not installed (load_sweep then gives lists)")
    _make_store(tmp_path)
    trials, evals = igoal.load_sweep(tmp_path)
    assert isinstance(trials, pd.DataFrame) and isinstance(evals, pd.DataFrame)
    assert list(trials["dqn.learning_rate"]) == [0.0005, 0.002]
    assert evals.groupby("trial")["success_rate"].max().to_dict() == {0: 0.75}
    assert evals["mean_success_length"].isna().sum() == 1


def test_load_sweep_refuses_a_folder_without_a_store(tmp_path):
    with pytest.raises(FileNotFoundError, match="igoal sweep FILE --out DIR"):
        igoal.load_sweep(tmp_path)


def test_load_sweep_reads_a_store_the_cli_wrote(tmp_path):
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "her-easy-4-2"\nseeds = 2\nsteps = 400\nnum_envs = 4\n'
        "[dqn]\nbuffer_size = 20000\nlearning_starts = 100\nhidden = [16]\n"
        "[eval]\ninterval = 200\nepisodes = 20\n"
        '[grid]\n"dqn.learning_rate" = [5e-4, 2e-3]\n'
    )
    out = tmp_path / "out"
    subprocess.run(
        [binary, "sweep", str(sweep), "--out", str(out), "--jobs", "2"],
        check=True,
        capture_output=True,
        timeout=300,
    )
    trials, evals = igoal.load_sweep(out, pandas=False)
    assert [t["status"] for t in trials] == ["done", "done"]
    assert [t["dqn.learning_rate"] for t in trials] == [0.0005, 0.002]
    assert len(evals) == 2 * 2 * 2
    for trial in trials:
        seeds_csv = Path(trial["folder"]) / "seeds.csv"
        assert len(seeds_csv.read_text().splitlines()) == 1 + 2 * 2
