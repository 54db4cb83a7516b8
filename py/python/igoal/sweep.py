"""Sweep stores from Python: ``igoal.load_sweep``, and the writer ``igoal.tune.sweep`` uses.

``igoal sweep FILE --out DIR`` keeps its results in the SQLite store ``DIR/sweep.sqlite``
(tables ``sweep``, ``trials``, ``evals``; the schema is ``src/sweep/schema.sql`` in the
repository). This module reads it with the standard library's ``sqlite3``: no Rust is
involved, and a store can be read while a sweep is still writing it (WAL mode: a reader
sees the trials committed so far).

``SweepLock`` and ``StoreWriter`` write a store the way ``igoal sweep`` does (the same
schema, which the extension carries, the same statements, the same lock file), so a store
started by the CLI can be finished on Ray and the other way round. They are the store side
of ``igoal.tune.sweep``; they need no Ray.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sqlite3
import time
from collections.abc import Iterable, Sequence
from contextlib import closing
from pathlib import Path
from typing import Any, NamedTuple

from igoal.runs import want_pandas

STORE_FILE = "sweep.sqlite"
SCHEMA_VERSION = 1
LOCK_FILE = "sweep.lock"
# How long a sweep waits for the lock, as the CLI does: `--status` takes it for an instant.
LOCK_PATIENCE = 0.5

# The metric columns of ``evals``, in the store's order (``SEED_METRICS`` in the Rust core).
METRICS = (
    "success_rate",
    "mean_success_length",
    "mean_td_error",
    "chosen_td_error",
    "candidate_td_error",
    "ranked_fraction",
)

# The columns of ``trials``, in the order ``load_sweep`` gives them; each override key
# (e.g. ``dqn.learning_rate``) follows as a column of its own.
TRIAL_COLUMNS = (
    "id",
    "status",
    "median_final_success",
    "seconds",
    "overrides",
    "error",
    "attempts",
    "pid",
    "started",
    "finished",
    "folder",
    "config",
)


class SweepData(NamedTuple):
    """What ``load_sweep`` returns: pandas DataFrames, or lists of dicts."""

    trials: Any
    evals: Any


def _store_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    store = path / STORE_FILE if path.is_dir() else path
    if not store.is_file():
        raise FileNotFoundError(
            f"{store}: no sweep store; run `igoal sweep FILE --out DIR` first "
            f"(then pass DIR or DIR/{STORE_FILE})"
        )
    return store


def load_sweep(path: str | os.PathLike, *, pandas: bool | None = None) -> SweepData:
    """Reads a sweep's store.

    Args:
        path: the sweep's output folder (``--out DIR``) or its ``sweep.sqlite``.
        pandas: ``True`` for DataFrames (an ImportError naming ``igoal[pandas]`` without
            pandas), ``False`` for lists of dicts; by default DataFrames when pandas is
            installed, else lists with a warning that says so.

    Returns:
        ``SweepData(trials, evals)``. ``trials`` has a row per trial: ``id``, ``status``
        (``pending``, ``running``, ``done``, ``failed``), ``median_final_success`` and
        ``seconds`` (None until done), ``overrides`` (a dict of the dotted keys the grid
        and random draws set), ``error``, ``attempts``, ``pid``, ``started`` and
        ``finished`` (unix seconds), ``folder`` (the trial's run folder, absolute),
        ``config`` (the resolved run config, TOML), then a column per override key.
        ``evals`` has a row per evaluation of each seed of each done trial: ``trial``,
        ``seed``, ``step`` and the metrics of ``seeds.csv`` (``success_rate``,
        ``mean_success_length``, ``mean_td_error``, ``chosen_td_error``,
        ``candidate_td_error``, ``ranked_fraction``; NaN where undefined).
    """
    store = _store_path(path)
    with closing(sqlite3.connect(store)) as conn:
        conn.row_factory = sqlite3.Row
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version != SCHEMA_VERSION:
            raise ValueError(
                f"{store}: store schema version {version}; this igoal reads version "
                f"{SCHEMA_VERSION}"
            )
        trial_rows = conn.execute("SELECT * FROM trials ORDER BY id").fetchall()
        cursor = conn.execute("SELECT * FROM evals ORDER BY trial, seed, step")
        eval_columns = [column[0] for column in cursor.description]
        eval_rows = cursor.fetchall()

    keys: list[str] = []
    trials = []
    for row in trial_rows:
        record = {column: row[column] for column in TRIAL_COLUMNS}
        record["overrides"] = json.loads(record["overrides"])
        record["folder"] = str((store.parent / record["folder"]).resolve())
        for key, value in record["overrides"].items():
            if key not in TRIAL_COLUMNS:
                record[key] = value
                if key not in keys:
                    keys.append(key)
        trials.append(record)
    metrics = eval_columns[3:]
    evals = []
    for row in eval_rows:
        record = dict(zip(eval_columns, row))
        for metric in metrics:
            # The store keeps NaN as NULL.
            if record[metric] is None:
                record[metric] = math.nan
        evals.append(record)

    if not want_pandas(pandas, "load_sweep"):
        return SweepData(trials, evals)
    import pandas as pd

    return SweepData(
        pd.DataFrame(trials, columns=[*TRIAL_COLUMNS, *keys]),
        pd.DataFrame(evals, columns=eval_columns),
    )


class SweepLock:
    """The exclusive right to write the store of the sweep in ``out``: an OS lock
    (``flock``) on ``out/sweep.lock`` holding this process's pid, the lock ``igoal sweep``
    takes, so the CLI and Python sweeps exclude each other. The OS drops it when the process
    dies however it dies; use it as a context manager."""

    def __init__(self, out: str | os.PathLike) -> None:
        import fcntl

        self._fcntl = fcntl
        path = Path(out) / LOCK_FILE
        self._file = open(path, "a+")  # noqa: SIM115 - held until release()
        started = time.monotonic()
        while True:
            try:
                fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() - started < LOCK_PATIENCE:
                    time.sleep(0.02)
                    continue
                self._file.seek(0)
                holder = self._file.read().strip() or "unknown"
                self._file.close()
                raise RuntimeError(
                    f"{out} is being written by another sweep (pid {holder}; it holds "
                    f"{path}): wait for it to finish, or give this one another out folder"
                ) from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"{os.getpid()}\n")
        self._file.flush()

    def release(self) -> None:
        if not self._file.closed:
            self._fcntl.flock(self._file.fileno(), self._fcntl.LOCK_UN)
            self._file.close()

    def __enter__(self) -> SweepLock:
        return self

    def __exit__(self, *_: object) -> None:
        self.release()


def rounded(value: float) -> float:
    """igoal's number rule (src/output/number.rs): a non-whole value to 13 significant
    digits, whole numbers, NaN and infinities as they are; the CLI's store keeps metrics so."""
    if not math.isfinite(value) or value == int(value):
        return value
    return float(f"{value:.12e}")


def _finite(value: float | None) -> float | None:
    """NaN as SQL NULL, a metric rounded (``rounded``), as the store keeps it."""
    return None if value is None or math.isnan(value) else rounded(float(value))


def median_final_success(rows: Iterable[Sequence[Any]]) -> float | None:
    """The median over seeds of each seed's last success rate, from ``(seed, step,
    success_rate, ...)`` rows, as the Rust run computes it (linear interpolation between
    the two middle values, NaN left out); None without one."""
    last: dict[int, tuple[int, float | None]] = {}
    for seed, step, success, *_ in rows:
        if seed not in last or step > last[seed][0]:
            last[seed] = (step, success)
    finals = sorted(s for _, s in last.values() if s is not None and math.isfinite(s))
    if not finals:
        return None
    # numpy's linear percentile at 0.5, written as the Rust core writes it (bit for bit).
    h = (len(finals) - 1) * 0.5
    lo = math.floor(h)
    hi = min(lo + 1, len(finals) - 1)
    return finals[lo] + (h - lo) * (finals[hi] - finals[lo])


def _is_complete_run(folder: Path) -> bool:
    """Whether ``folder`` holds a complete run, as ``RunFolder::read`` decides: its status
    file says ``complete``, or (a run from before status files) it has ``summary.json``."""
    if not (folder / "config.toml").exists():
        return False
    try:
        return (folder / "status").read_text().strip() == "complete"
    except FileNotFoundError:
        return (folder / "summary.json").exists()
    except OSError:
        return False


def refuse_orphan_trials(out: Path, store: Path) -> None:
    """Refuses to start a new store in ``out`` while ``out/trials/`` holds trial folders, as
    ``igoal sweep`` does: the store that recorded them is missing or empty (deleted, or
    replaced by hand), and a new sweep would train over them (with a changed sweep file,
    other hyperparameters into a finished trial's folder). Raises ``RuntimeError`` naming
    the folders, the complete ones, and how to go on."""
    trials = out / "trials"
    try:
        names = [entry.name for entry in trials.iterdir()]
    except FileNotFoundError:
        return
    if not names:
        return
    names.sort(key=lambda name: (int(name) if name.isdigit() else float("inf"), name))
    complete = [name for name in names if _is_complete_run(trials / name)]
    shown = 10

    def show(items: list[str]) -> str:
        more = f" and {len(items) - shown} more" if len(items) > shown else ""
        return ", ".join(items[:shown]) + more

    raise RuntimeError(
        f"{store} records no sweep (it is missing or empty), but {trials} holds {len(names)} "
        f"trial folder(s) ({show(names)}), {len(complete)} of them complete "
        f"({show(complete) if complete else 'none'}): a new sweep would train over them. "
        f"Restore the store from a copy and run again, or move {trials} away to start "
        "afresh, or give this sweep another out folder"
    )


class StoreWriter:
    """A sweep store opened for writing (the caller holds the ``SweepLock``), made from the
    plan of ``igoal._native.sweep_plan``: the schema created if the store is new, the
    sweep and its trials recorded, or, for an existing store, checked to be the same
    trials. Each method is one transaction, with the statements ``igoal sweep`` runs."""

    def __init__(self, out: str | os.PathLike, plan: dict[str, Any]) -> None:
        self.out = Path(out)
        self.path = self.out / STORE_FILE
        self.plan = plan
        # Autocommit: every write below is an explicit BEGIN IMMEDIATE ... COMMIT.
        self._conn = sqlite3.connect(
            self.path, timeout=10.0, isolation_level=None, check_same_thread=False
        )
        mode = self._conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise RuntimeError(f"{self.path}: could not switch to WAL mode (journal mode {mode})")
        # FULL: a commit is on disk before the trial counts as done.
        self._conn.execute("PRAGMA synchronous = FULL")
        self._conn.execute("PRAGMA foreign_keys = ON")
        if self._version() == 0:
            self._conn.executescript(
                f"BEGIN IMMEDIATE;\n{plan['schema']}\n"
                f"PRAGMA user_version = {SCHEMA_VERSION};\nCOMMIT;"
            )
        version = self._version()
        if version != SCHEMA_VERSION:
            raise ValueError(
                f"{self.path}: store schema version {version}, this igoal reads version "
                f"{SCHEMA_VERSION}; use the igoal that made it, or a new out folder"
            )
        stored = self._conn.execute("SELECT file, hash FROM sweep WHERE id = 1").fetchone()
        if stored is None:
            try:
                refuse_orphan_trials(self.out, self.path)
            except BaseException:
                self._conn.close()
                raise
            self._init()
        else:
            self._check_same(*stored)

    def close(self) -> None:
        self._conn.close()

    def _version(self) -> int:
        return self._conn.execute("PRAGMA user_version").fetchone()[0]

    def _write(self, statements: Iterable[tuple[str, Sequence[Any]]]) -> None:
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            for sql, values in statements:
                self._conn.execute(sql, values)
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        self._conn.execute("COMMIT")

    def _init(self) -> None:
        plan = self.plan
        from igoal import __version__

        statements = [
            (
                "INSERT INTO sweep (id, file, text, hash, created, igoal_version) "
                "VALUES (1, ?, ?, ?, ?, ?)",
                (plan["file"], plan["text"], plan["hash"], time.time(), __version__),
            )
        ]
        statements += [
            (
                "INSERT INTO trials (id, config, overrides, status, folder) "
                "VALUES (?, ?, ?, 'pending', ?)",
                (trial["id"], trial["config"], trial["overrides"], trial["folder"]),
            )
            for trial in plan["trials"]
        ]
        self._write(statements)

    def _check_same(self, stored_file: str, stored_hash: str) -> None:
        stored = {
            row[0]: (row[1], row[2])
            for row in self._conn.execute("SELECT id, overrides, config FROM trials")
        }
        now = {trial["id"]: (trial["overrides"], trial["config"]) for trial in self.plan["trials"]}
        if stored == now:
            return
        changed = sorted(
            f"#{id} {stored[id][0]}" for id in stored.keys() & now.keys() if stored[id] != now[id]
        )
        gone = sorted(f"#{id} {stored[id][0]}" for id in stored.keys() - now.keys())
        new = sorted(f"#{id} {now[id][0]}" for id in now.keys() - stored.keys())
        lines = [f"  trials: {len(stored)} in the store, {len(now)} now"]
        groups = (("changed", changed), ("only in the store", gone), ("only in the file now", new))
        for what, items in groups:
            if items:
                more = f"; and {len(items) - 5} more" if len(items) > 5 else ""
                lines.append(f"  {what}: {'; '.join(items[:5])}{more}")
        raise ValueError(
            f"{self.path} holds the trials of {stored_file} as it was (hash {stored_hash}); "
            f"{self.plan['file']} (hash {self.plan['hash']}) now resolves to other trials, and "
            "their results are not mixed:\n" + "\n".join(lines) + "\nrun the original file to "
            "finish the stored sweep, or give the changed one a new out folder"
        )

    def statuses(self) -> dict[int, str]:
        return dict(self._conn.execute("SELECT id, status FROM trials"))

    def reset(self, ids: Iterable[int]) -> None:
        """Sets trials back to pending, their run folders removed first (a kill between the
        two leaves them to be reset again) and their evaluation rows deleted."""
        ids = list(ids)
        self.remove_folders(ids)
        statements: list[tuple[str, Sequence[Any]]] = []
        for id in ids:
            statements.append(("DELETE FROM evals WHERE trial = ?", (id,)))
            statements.append(
                (
                    "UPDATE trials SET status = 'pending', error = NULL, started = NULL, "
                    "finished = NULL, seconds = NULL, median_final_success = NULL WHERE id = ?",
                    (id,),
                )
            )
        self._write(statements)

    def remove_folders(self, ids: Iterable[int]) -> None:
        for id in ids:
            folder = self.out / self.plan["trials"][id]["folder"]
            if folder.exists():
                shutil.rmtree(folder)

    def mark_running(self, id: int) -> None:
        self._write(
            [
                (
                    "UPDATE trials SET status = 'running', pid = ?, attempts = attempts + 1, "
                    "started = ? WHERE id = ?",
                    (os.getpid(), time.time(), id),
                )
            ]
        )

    def finish(self, id: int, rows: Sequence[Sequence[Any]], seconds: float) -> None:
        """Writes a trial's evaluation rows (``(seed, step, *METRICS)``) and marks it done,
        in one transaction."""
        columns = ", ".join(METRICS)
        placeholders = ", ".join("?" * (3 + len(METRICS)))
        insert = f"INSERT INTO evals (trial, seed, step, {columns}) VALUES ({placeholders})"
        statements: list[tuple[str, Sequence[Any]]] = [
            (insert, (id, seed, step, *(_finite(value) for value in metrics)))
            for seed, step, *metrics in rows
        ]
        statements.append(
            (
                "UPDATE trials SET status = 'done', error = NULL, finished = ?, seconds = ?, "
                "median_final_success = ? WHERE id = ?",
                (time.time(), seconds, _finite(median_final_success(rows)), id),
            )
        )
        self._write(statements)

    def fail(self, id: int, error: str, seconds: float) -> None:
        self._write(
            [
                (
                    "UPDATE trials SET status = 'failed', error = ?, finished = ?, seconds = ? "
                    "WHERE id = ?",
                    (error, time.time(), seconds, id),
                )
            ]
        )


def run_sweep(
    path: str | os.PathLike,
    out: str | os.PathLike,
    *,
    learner: str | None = None,
    jobs: int = 1,
    population_size: int | None = None,
    retry_failed: bool = False,
    threads: int | None = None,
) -> dict[str, Any]:
    """Trains the sweep file at ``path`` into ``out`` (its store and a run folder per trial),
    exactly as ``igoal sweep FILE --out OUT`` does, resuming a stopped sweep the same way:
    ``learner`` is ``--learner`` (``jax``: the pending trials that share a network shape
    train as one JAX population, on the GPU where there is one), ``population_size``
    ``--population-size``, ``jobs``, ``retry_failed`` and ``threads`` the flags of those
    names. Returns the outcome ``igoal sweep --json`` prints (``ran``, ``seconds``, the
    store's counts and best trials); ``load_sweep(out)`` reads the store. The training runs
    with the GIL released; bad input is a ``ValueError`` naming the problem.
    """
    from igoal import _native

    text = _native.sweep_run(
        os.fspath(path), os.fspath(out), learner, int(jobs), population_size,
        bool(retry_failed), threads,
    )
    return json.loads(text)
