"""igoal.load_sweep and the store writer of igoal.tune.sweep (no Ray needed here).

Some tests build a store with the repository's schema (``src/sweep/schema.sql``, the file
the Rust side creates its stores from) and rows written the way the Rust side writes
them; others run a real sweep with the CLI binary named by ``IGOAL_BIN`` (set by
``scripts/test.sh`` after the Rust tests built it) and are skipped without one.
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
from igoal import _native
from igoal.sweep import StoreWriter, SweepLock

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


TINY_SWEEP = (
    'base = "her-easy-4-2"\nseeds = 2\nsteps = 400\nnum_envs = 4\n'
    "[dqn]\nbuffer_size = 20000\nlearning_starts = 100\nhidden = [16]\n"
    "[eval]\ninterval = 200\nepisodes = 20\n"
    '[grid]\n"dqn.learning_rate" = [5e-4, 2e-3]\n'
)


def _binary() -> str:
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    return binary


def _plan(folder: Path, text: str) -> dict:
    sweep = folder / "sweep.toml"
    sweep.write_text(text)
    return json.loads(_native.sweep_plan(sweep))


def test_load_sweep_reads_a_store_the_cli_wrote(tmp_path):
    binary = _binary()
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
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
    # The extension resolves the file into the very trials the CLI stored.
    plan = json.loads(_native.sweep_plan(sweep))
    assert [(t["id"], t["config"], t["overrides"]) for t in plan["trials"]] == [
        (t["id"], t["config"], json.dumps(t["overrides"], separators=(",", ":")))
        for t in trials
    ]


def test_sweep_plan_refuses_a_bad_file_naming_the_key_and_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"sweep\.toml.*`grid\.dqn\.learning_rate` is an empty list"):
        _plan(tmp_path, 'base = "her-easy-4-2"\n[grid]\n"dqn.learning_rate" = []\n')
    with pytest.raises(ValueError, match=r"sweep\.toml.*no_such_knob"):
        _plan(tmp_path, 'base = "her-easy-4-2"\n[grid]\n"dqn.no_such_knob" = [1]\n')


def test_store_writer_writes_what_load_sweep_reads_and_refuses_other_trials(tmp_path):
    plan = _plan(tmp_path, TINY_SWEEP)
    writer = StoreWriter(tmp_path, plan)
    writer.mark_running(0)
    nan = math.nan
    writer.finish(0, [(0, 200, 0.5, nan, nan, nan, nan, 0.0), (1, 200, 0.25, 3.0, nan, nan, nan, 0.0),
                      (0, 400, 0.75, 3.5, 0.1, 0.2, 0.3, 0.0), (1, 400, 1.0, 2.0, nan, nan, nan, 0.0)], 1.5)
    writer.mark_running(1)
    writer.close()
    trials, evals = igoal.load_sweep(tmp_path, pandas=False)
    assert [(t["status"], t["attempts"]) for t in trials] == [("done", 1), ("running", 1)]
    # The median of the seeds' last success rates (0.75 and 1.0).
    assert trials[0]["median_final_success"] == 0.875
    assert len(evals) == 4 and math.isnan(evals[0]["mean_success_length"])
    # Reopened with the same file: the trials are the store's; a kill's running trial resets.
    (tmp_path / "trials" / "1").mkdir(parents=True)
    writer = StoreWriter(tmp_path, plan)
    writer.reset([1])
    assert writer.statuses() == {0: "done", 1: "pending"}
    assert not (tmp_path / "trials" / "1").exists()
    writer.close()
    other = _plan(tmp_path, TINY_SWEEP.replace("2e-3]", "2e-3, 1e-2]"))
    with pytest.raises(ValueError, match=r"(?s)now resolves to other trials.*2 in the store, 3 now.*#2"):
        StoreWriter(tmp_path, other)


def test_a_python_sweep_lock_keeps_the_cli_out(tmp_path):
    binary = _binary()
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
    out = tmp_path / "out"
    out.mkdir()
    with SweepLock(out):
        refused = subprocess.run(
            [binary, "sweep", str(sweep), "--out", str(out)], capture_output=True, text=True, timeout=60
        )
        assert refused.returncode != 0
        assert f"is being written by another sweep (pid {os.getpid()}" in refused.stderr
        with pytest.raises(RuntimeError, match="is being written by another sweep"):
            SweepLock(out)
    # Released: the lock is free for the next sweep.
    SweepLock(out).release()


def test_cli_ray_without_a_venv_names_the_setup(tmp_path):
    binary = _binary()
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
    refused = subprocess.run(
        [binary, "sweep", str(sweep), "--out", str(tmp_path / "out"), "--ray", "local"],
        env={**os.environ, "IGOAL_VENV": str(tmp_path / "no-venv")},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert refused.returncode != 0
    assert "py/setup_venv.sh" in refused.stderr and "no-venv" in refused.stderr


def test_run_sweep_trains_what_the_cli_trains(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
    outcome = igoal.run_sweep(sweep, tmp_path / "door", jobs=2)
    assert outcome["ran"] == 2
    door, door_evals = igoal.load_sweep(tmp_path / "door", pandas=False)
    assert [t["status"] for t in door] == ["done", "done"]
    binary = _binary()
    subprocess.run(
        [binary, "sweep", str(sweep), "--out", str(tmp_path / "cli"), "--jobs", "2"],
        check=True, capture_output=True, timeout=300,
    )
    cli, cli_evals = igoal.load_sweep(tmp_path / "cli", pandas=False)
    assert [t["median_final_success"] for t in door] == [t["median_final_success"] for t in cli]
    strip = lambda rows: [{k: v for k, v in row.items() if k != "seconds"} for row in rows]
    assert strip(door_evals) == strip(cli_evals)
    # Run again: the store is done, nothing trains.
    assert igoal.run_sweep(sweep, tmp_path / "door")["ran"] == 0
    with pytest.raises(ValueError, match="learner"):
        igoal.run_sweep(sweep, tmp_path / "other", learner="torch")


def test_run_sweep_with_the_jax_learner(tmp_path):
    pytest.importorskip("jax", reason="learner='jax' needs JAX in this interpreter")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
    outcome = igoal.run_sweep(sweep, tmp_path / "out", learner="jax")
    assert outcome["ran"] == 2
    trials, _ = igoal.load_sweep(tmp_path / "out", pandas=False)
    assert [t["status"] for t in trials] == ["done", "done"]
    config = (Path(trials[0]["folder"]) / "config.toml").read_text()
    assert 'learner = "jax"' in config
