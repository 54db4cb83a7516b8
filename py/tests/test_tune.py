"""igoal.tune: Ray is an optional extra. The tests on a local Ray instance are opt-in
(IGOAL_TEST_RAY=1; CI sets it): Ray is about 535 MB installed (24 s to install here), and
some of our machines have had under 300 MB of free disk. The sweep-file test also needs the
CLI binary named by IGOAL_BIN (scripts/test.sh sets it), whose store it compares with."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray_opt_in = pytest.mark.skipif(
    os.environ.get("IGOAL_TEST_RAY") != "1",
    reason="the Ray Tune tests are opt-in: IGOAL_TEST_RAY=1 (scripts/test.sh then installs ray[tune])",
)


def test_igoal_imports_without_ray_and_tune_names_the_extra():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "import igoal\n"
        "try:\n"
        "    import igoal.tune\n"
        "except ImportError as error:\n"
        "    print(error)\n"
        "else:\n"
        "    raise SystemExit('igoal.tune imported without ray')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'igoal[tune]'" in done.stdout


def test_run_config_merges_dotted_keys():
    pytest.importorskip("ray.tune", reason="Ray Tune is not installed (pip install 'igoal[tune]')")
    import igoal.tune

    config = igoal.tune.run_config(
        {"base": "her-easy-4-2", "steps": 1234, "dqn.learning_rate": 1e-3, "eval": {"episodes": 7}}
    )
    assert config["env"] == "digitflip:4,2"
    assert config["steps"] == 1234
    assert config["dqn"]["learning_rate"] == pytest.approx(1e-3)
    assert config["eval"]["episodes"] == 7
    with pytest.raises(ValueError, match="unknown field"):
        igoal.tune.run_config({"dqn.no_such_knob": 1})


@ray_opt_in
def test_two_trial_sweep_on_a_local_ray(tmp_path):
    ray = pytest.importorskip("ray")
    from ray import tune

    import igoal.tune

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        tuner = tune.Tuner(
            tune.with_resources(igoal.tune.trainable, {"cpu": 1}),
            param_space={
                "base": "her-easy-4-2",
                "seeds": 1,
                "steps": 3000,
                "num_envs": 8,
                "eval.interval": 1000,
                "eval.episodes": 20,
                "dqn.learning_starts": 200,
                "dqn.learning_rate": tune.grid_search([2e-4, 1e-3]),
            },
            tune_config=tune.TuneConfig(metric="success_rate", mode="max"),
            run_config=tune.RunConfig(storage_path=str(tmp_path), name="sweep", verbose=0),
        )
        results = tuner.fit()
        assert len(results) == 2
        assert not results.errors
        for result in results:
            history = result.metrics_dataframe
            assert list(history["step"]) == [1000, 2000, 3000]
            assert list(history["training_iteration"]) == [1, 2, 3]
            assert history["success_rate"].between(0, 1).all()
            # Every seed's evaluation rides along with the medians.
            assert list(history["evals/0/step"]) == [1000, 2000, 3000]
            assert history["evals/0/success_rate"].between(0, 1).all()
    finally:
        ray.shutdown()


SWEEP_FILE = (
    'base = "her-easy-4-2"\nseeds = 2\nsteps = 400\nnum_envs = 4\n'
    "[dqn]\nbuffer_size = 20000\nlearning_starts = 100\nhidden = [16]\n"
    "[eval]\ninterval = 200\nepisodes = 20\n"
    '[grid]\n"dqn.learning_rate" = [5e-4, 2e-3]\n'
)


def _store_rows(out: Path) -> tuple[list[tuple], list[tuple], list[tuple]]:
    """The trials (what a sweep decides: id, config, overrides, folder, status, final
    success, attempts) and every evaluation row of the store in ``out``, NULLs as None."""
    conn = sqlite3.connect(out / "sweep.sqlite")
    try:
        trials = conn.execute(
            "SELECT id, config, overrides, folder, status, median_final_success FROM trials "
            "ORDER BY id"
        ).fetchall()
        attempts = conn.execute("SELECT id, attempts FROM trials ORDER BY id").fetchall()
        evals = conn.execute("SELECT * FROM evals ORDER BY trial, seed, step").fetchall()
    finally:
        conn.close()
    return trials, attempts, evals


@ray_opt_in
def test_a_sweep_file_on_a_local_ray_gives_the_local_sweep_and_resumes(tmp_path):
    """The same two-trial file through the CLI and through Ray: the same trials (ids,
    resolved configs, seeds) and the same evaluation rows, bit for bit; the CLI reads the
    Ray store; a killed Ray sweep run again (by `igoal sweep --ray`) trains only the trial
    it left running."""
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    ray = pytest.importorskip("ray")
    import igoal.tune

    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SWEEP_FILE)
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    subprocess.run(
        [binary, "sweep", str(sweep_file), "--out", str(local)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    local_trials, _, local_evals = _store_rows(local)
    assert [t[4] for t in local_trials] == ["done", "done"]
    assert len(local_evals) == 2 * 2 * 2  # trials x seeds x evaluations

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        started = time.monotonic()
        trials, evals = igoal.tune.sweep(sweep_file, on_ray, pandas=False)
        print(f"two trials on Ray: {time.monotonic() - started:.1f} s")
        assert [t["status"] for t in trials] == ["done", "done"]
        ray_trials, ray_attempts, ray_evals = _store_rows(on_ray)
        assert ray_trials == local_trials
        assert ray_evals == local_evals
        assert ray_attempts == [(0, 1), (1, 1)]
        for trial in trials:
            assert (Path(trial["folder"]) / "seeds.csv").is_file()

        # The CLI reads the store Ray wrote, and sees no sweep writing it.
        status = subprocess.run(
            [binary, "sweep", "--status", "--out", str(on_ray), "--json"],
            check=True,
            capture_output=True,
            text=True,
            timeout=60,
        )
        summary = json.loads(status.stdout)
        assert summary["counts"]["done"] == 2 and summary["active"] is None

    finally:
        ray.shutdown()

    # What a kill while trial 1 trains leaves: trial 1 running, its rows not written, part
    # of its run folder. The CLI's --ray (a Ray instance of its own) resumes it.
    conn = sqlite3.connect(on_ray / "sweep.sqlite")
    with conn:
        conn.execute("UPDATE trials SET status = 'running', attempts = 2 WHERE id = 1")
        conn.execute("DELETE FROM evals WHERE trial = 1")
    conn.close()
    (on_ray / "trials" / "1" / "snapshots").mkdir(exist_ok=True)
    resumed = subprocess.run(
        [binary, "sweep", str(sweep_file), "--out", str(on_ray), "--ray", "local", "--json"],
        env={**os.environ, "IGOAL_VENV": sys.prefix},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads(resumed.stdout)["counts"]["done"] == 2  # Ray's messages on stderr
    ray_trials, ray_attempts, ray_evals = _store_rows(on_ray)
    assert ray_trials == local_trials
    assert ray_evals == local_evals
    assert ray_attempts == [(0, 1), (1, 3)]  # trial 0 not run again

    # Everything done: nothing runs (and no Ray starts).
    igoal.tune.sweep(sweep_file, on_ray)
    assert _store_rows(on_ray)[1] == [(0, 1), (1, 3)]
    assert not ray.is_initialized()


def test_the_store_callback_records_a_failed_trial_and_pickles_without_the_store(tmp_path):
    """What the driver writes when Tune reports a trial's error (no Ray instance needed):
    failed, with the error, and none of the rows it reported before failing."""
    pytest.importorskip("ray.tune", reason="Ray Tune is not installed (pip install 'igoal[tune]')")
    import pickle

    import igoal
    import igoal.tune
    from igoal.sweep import StoreWriter

    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SWEEP_FILE)
    writer = StoreWriter(tmp_path, json.loads(igoal._native.sweep_plan(sweep_file)))
    callback = igoal.tune._StoreCallback(writer)

    class Trial:
        config = {"sweep_trial": 1, "base": "...", "out": "..."}

        def get_error(self):
            return RuntimeError("a worker died")

    trial = Trial()
    callback.on_trial_start(0, [trial], trial)
    point = {"seed": 0, "step": 200, **{metric: 0.5 for metric in igoal.sweep.METRICS}}
    callback.on_trial_result(0, [trial], trial, {"evals": {"0": point}})
    callback.on_trial_error(0, [trial], trial)
    writer.close()
    trials, evals = igoal.load_sweep(tmp_path, pandas=False)
    assert [(t["status"], t["attempts"]) for t in trials] == [("pending", 0), ("failed", 1)]
    assert trials[1]["error"] == "a worker died"
    assert evals == []
    # Tune pickles its callbacks; the store connection stays behind.
    assert pickle.loads(pickle.dumps(callback)).writer is None


# summary.json keys that time a run: the only bytes two runs of the same command differ in.
TIMINGS = {"seconds", "env_steps_per_second"}


def _without_timings(value):
    if isinstance(value, dict):
        return {key: _without_timings(item) for key, item in value.items() if key not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(item) for item in value]
    return value


def _folder_bytes(root: Path) -> dict[str, object]:
    """Every file under ``root`` by its relative path: its bytes, a summary.json's JSON
    without its timings, metrics.jsonl's lines without their wall times; lock files (a pid)
    left out, and a TensorBoard event file and provenance.json only as present (the event
    file's name and records carry the wall clock and the pid, provenance.json the command
    line and the clock)."""
    files = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file() or path.name == "train.lock":
            continue
        name = str(path.relative_to(root))
        if path.name == "summary.json":
            files[name] = _without_timings(json.loads(path.read_text()))
        elif path.name == "metrics.jsonl":
            lines = [json.loads(line) for line in path.read_text().splitlines()]
            files[name] = [{k: v for k, v in line.items() if k != "wall_time"} for line in lines]
        elif path.name == "provenance.json":
            files[name] = True
        elif path.name.startswith("events.out.tfevents."):
            files[str(path.parent.relative_to(root)) + "/events.out.tfevents"] = True
        else:
            files[name] = path.read_bytes()
    return files


def _igoal_binary() -> str:
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    return binary


@ray_opt_in
def test_reproduce_on_a_local_ray_writes_the_local_runs_bytes_and_resumes(tmp_path):
    """`igoal reproduce digitflip --smoke --ray` (the difficulty map's cells, a preset
    without variants, experiments with held-out stages: every kind of task) on a local Ray
    writes the files of `igoal reproduce digitflip --smoke`, byte for byte (summary.json but
    its timings). Its first run has a task fail (a file where a variant's snapshots go): the
    others complete, and the same command run again trains only that one."""
    binary = _igoal_binary()
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    local.mkdir()
    on_ray.mkdir()
    command = [binary, "reproduce", "digitflip", "--smoke", "--out", "runs"]
    # The same relative --out from folders of their own: the paths written in the files
    # (snapshots' parent run, configs' held-out pools) are then the same text.
    subprocess.run(command, cwd=local, check=True, capture_output=True, timeout=300)
    env = {**os.environ, "IGOAL_VENV": sys.prefix}
    blocked = on_ray / "runs/competent/igoal-competent/eher-difficult-adversary/snapshots"
    blocked.parent.mkdir(parents=True)
    blocked.write_text("not a folder")
    started = time.monotonic()
    failed = subprocess.run(
        [*command, "--ray"], cwd=on_ray, env=env, capture_output=True, text=True, timeout=600
    )
    print(f"reproduce digitflip --smoke on Ray: {time.monotonic() - started:.1f} s")
    assert failed.returncode != 0
    assert "igoal-competent/eher-difficult-adversary failed" in failed.stderr, failed.stderr[-3000:]
    assert "the same command trains only the rest" in failed.stderr
    tasks = int(failed.stderr.split(" task(s) on Ray")[0].rsplit(" ", 1)[1])
    assert tasks == 63 + 1 + 6 + 5 + 6 + 6 + 6  # cells, her-hard, every experiment's stages
    blocked.unlink()
    resumed = subprocess.run(
        [*command, "--ray", "local", "--json"],
        cwd=on_ray,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "igoal reproduce --ray: 1 task(s) on Ray" in resumed.stderr
    assert [s["name"] for s in json.loads(resumed.stdout)][0] == "difficulty-map"
    expected, got = _folder_bytes(local / "runs"), _folder_bytes(on_ray / "runs")
    assert sorted(got) == sorted(expected)
    assert len(expected) > 300
    for name in expected:
        assert got[name] == expected[name], name


def test_reproduce_on_ray_without_ray_names_the_extra(tmp_path):
    """A venv whose Python cannot import Ray: the CLI's error names the extra to install,
    before any task (her-hard, a run of its own, writes nothing before Ray starts)."""
    binary = _igoal_binary()
    no_ray = tmp_path / "no-ray"
    (no_ray / "ray").mkdir(parents=True)
    (no_ray / "ray" / "__init__.py").write_text("raise ImportError(\"No module named 'ray'\")\n")
    done = subprocess.run(
        [binary, "reproduce", "her-hard", "--smoke", "--out", str(tmp_path / "runs"), "--ray"],
        env={**os.environ, "IGOAL_VENV": sys.prefix, "PYTHONPATH": str(no_ray)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode != 0
    assert "pip install 'igoal[tune]'" in done.stderr
    assert "cannot import igoal.tune" in done.stderr
    assert not (tmp_path / "runs" / "her-hard" / "her-hard").exists()


@ray_opt_in
def test_reproduce_on_an_unreachable_ray_is_a_named_error(tmp_path):
    binary = _igoal_binary()
    pytest.importorskip("ray")
    done = subprocess.run(
        [binary, "reproduce", "her-hard", "--smoke", "--out", str(tmp_path / "runs")]
        + ["--ray", "127.0.0.1:1"],
        env={**os.environ, "IGOAL_VENV": sys.prefix},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode != 0
    assert "could not reach the Ray cluster at `127.0.0.1:1`" in done.stderr, done.stderr[-3000:]
    assert "nothing answers at 127.0.0.1:1" in done.stderr


def _orphaned_trials(out: Path) -> dict[Path, bytes]:
    """Trial folders without a store, as a store deleted by hand leaves them: trial 0
    complete, trial 1 incomplete. Returns every file with its bytes."""
    for id, status in ((0, "complete"), (1, "running")):
        folder = out / "trials" / str(id)
        folder.mkdir(parents=True)
        (folder / "config.toml").write_text('env = "digitflip:4,2"\n')
        (folder / "status").write_text(f"{status}\n")
        (folder / "seeds.csv").write_text(f"seed,step,success_rate\n0,200,0.{id}\n")
    return {path: path.read_bytes() for path in out.rglob("*") if path.is_file()}


def test_the_store_writer_refuses_a_missing_or_empty_store_over_trial_folders(tmp_path):
    """The Ray driver's store (no Ray needed): a store that is missing or empty while
    trials/ holds trial folders is refused as the CLI refuses it, naming the folders and the
    complete ones, and nothing is removed or trained over."""
    import igoal
    from igoal.sweep import StoreWriter

    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SWEEP_FILE)
    plan = json.loads(igoal._native.sweep_plan(sweep_file))
    out = tmp_path / "out"
    files = _orphaned_trials(out)
    for case in ("missing", "empty"):
        with pytest.raises(RuntimeError) as refused:
            StoreWriter(out, plan)
        message = str(refused.value)
        for words in ("records no sweep", "2 trial folder(s) (0, 1)", "1 of them complete (0)"):
            assert words in message, f"{case}: {message}"
        assert "Restore the store" in message and "another out folder" in message
        for path, data in files.items():
            assert path.read_bytes() == data, f"{case}: {path} was touched"
        # The refused call leaves an empty store (the schema, no sweep): the second case.
        assert (out / "sweep.sqlite").is_file()


@ray_opt_in
def test_a_ray_sweep_over_orphaned_trial_folders_is_refused(tmp_path):
    """``igoal.tune.sweep`` with its store deleted by hand: refused before Ray starts or
    any folder is removed (its pending trials' folders would otherwise be cleared)."""
    ray = pytest.importorskip("ray")
    import igoal.tune

    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SWEEP_FILE)
    out = tmp_path / "out"
    files = _orphaned_trials(out)
    for case in ("missing", "empty"):
        with pytest.raises(RuntimeError, match="records no sweep"):
            igoal.tune.sweep(sweep_file, out)
        for path, data in files.items():
            assert path.read_bytes() == data, f"{case}: {path} was touched"
        assert not ray.is_initialized()
