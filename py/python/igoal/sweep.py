"""Sweep stores from Python: ``igoal.load_sweep``.

``igoal sweep FILE --out DIR`` keeps its results in the SQLite store ``DIR/sweep.sqlite``
(tables ``sweep``, ``trials``, ``evals``; the schema is ``src/sweep/schema.sql`` in the
repository). This module reads it with the standard library's ``sqlite3``: no Rust is
involved, and a store can be read while a sweep is still writing it (WAL mode: a reader
sees the trials committed so far).
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
from contextlib import closing
from pathlib import Path
from typing import Any, NamedTuple

STORE_FILE = "sweep.sqlite"
SCHEMA_VERSION = 1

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
        pandas: ``True`` for DataFrames, ``False`` for lists of dicts; by default
            DataFrames when pandas is installed.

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

    if pandas is None:
        try:
            import pandas as pd  # noqa: F401
        except ImportError:
            pandas = False
        else:
            pandas = True
    if not pandas:
        return SweepData(trials, evals)
    import pandas as pd

    return SweepData(
        pd.DataFrame(trials, columns=[*TRIAL_COLUMNS, *keys]),
        pd.DataFrame(evals, columns=eval_columns),
    )
