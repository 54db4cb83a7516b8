"""Run and experiment folders from Python: ``igoal.load_run``.

``igoal train`` (and ``igoal.train(config, out=...)``) writes a run folder: ``config.toml``
(the resolved config), ``status`` (``running``, ``complete``, ``failed: ...``,
``interrupted: ...``), ``seeds.csv`` (a row per seed and evaluation), ``success.csv`` (the
median curve), figures, snapshots and, once it completed, ``summary.json``. An experiment
(a config with ``[[variants]]``) writes ``experiment.toml``, a run folder per variant, the
combined ``success.csv`` (``variant,episode,median,lq,uq``) and ``summary.json``. This
module reads both with the standard library (``csv``, ``json``, ``tomllib``); pandas, when
asked for, only shapes the tables.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PANDAS_HINT = "pip install 'igoal[pandas]'"


def want_pandas(pandas: bool | None, caller: str) -> bool:
    """Whether ``caller`` returns DataFrames: ``pandas=True`` needs pandas (an ImportError
    naming the extra otherwise); ``None`` uses it when installed and warns when not, so a
    list of dicts never comes back unannounced; ``False`` never uses it."""
    if pandas is False:
        return False
    try:
        import pandas as pd  # noqa: F401
    except ImportError as error:
        if pandas:
            raise ImportError(
                f"{caller}(pandas=True) needs pandas, which is not installed: {PANDAS_HINT}"
            ) from error
        warnings.warn(
            f"pandas is not installed, so {caller} returns lists of dicts; {PANDAS_HINT} "
            "for DataFrames, or pass pandas=False to ask for lists",
            UserWarning,
            stacklevel=3,
        )
        return False
    if pandas is None or pandas is True:
        return True
    raise TypeError(f"{caller}: pandas must be True, False or None, got {pandas!r}")


@dataclass
class Run:
    """A run folder as ``load_run`` reads it (``kind == "run"``), or an experiment folder
    (``kind == "experiment"``).

    Attributes:
        folder: the folder, absolute.
        kind: ``"run"`` or ``"experiment"``.
        status: the ``status`` file's line (``"complete"``, ``"running"``, ...); for a
            folder without one, ``"complete"`` when it has ``summary.json``, else
            ``"unknown"``.
        config: the resolved config (``config.toml``, or ``experiment.toml``: the base
            config with ``variants``), parsed.
        config_toml: that file's text.
        summary: ``summary.json`` parsed; None until the run or experiment completed.
        seeds: ``seeds.csv``'s rows (``seed``, ``step`` and the metrics; NaN where
            undefined); an experiment's are its variants' with a ``variant`` column first
            (the variant's folder name).
        success: ``success.csv``'s rows (``episode``, ``median``, ``lq``, ``uq``; an
            experiment's with ``variant`` first).
        variants: an experiment's variants, folder name to ``Run``, in the experiment's
            order (only those whose folder exists); empty for a run.
    """

    folder: Path
    kind: str
    status: str
    config: dict[str, Any]
    config_toml: str
    summary: dict[str, Any] | None
    seeds: Any
    success: Any
    variants: dict[str, Run] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.status == "complete"

    @property
    def median_final_success(self) -> float | None:
        """A run's median final success over its seeds (None until it completed); for an
        experiment, see each of ``summary["variants"]``."""
        if self.summary is None or self.kind != "run":
            return None
        return self.summary.get("median_final_success")


def _parse_toml(text: str, path: Path) -> dict[str, Any]:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ImportError:
            return {}
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML: {error}") from error


# Columns of whole numbers; every other numeric column is float (so a success rate of 0 is
# 0.0 like its neighbours, not an int).
_INT_COLUMNS = ("seed", "step", "episode")


def _number(column: str, text: str) -> Any:
    if column in _INT_COLUMNS:
        try:
            return int(text)
        except ValueError:
            pass
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        return text


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    if not path.is_file():
        return [], []
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        columns = list(reader.fieldnames or [])
        rows = [{key: _number(key, value) for key, value in row.items()} for row in reader]
    return columns, rows


def _status(folder: Path) -> str:
    path = folder / "status"
    if path.is_file():
        return path.read_text().strip() or "unknown"
    return "complete" if (folder / "summary.json").is_file() else "unknown"


def _summary(folder: Path) -> dict[str, Any] | None:
    path = folder / "summary.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON: {error}") from error


def _table(columns: list[str], rows: list[dict[str, Any]], pandas: bool) -> Any:
    if not pandas:
        return rows
    import pandas as pd

    return pd.DataFrame(rows, columns=columns)


def _slug(name: str) -> str:
    # The core's `run::slug`: lowercase ASCII letters and digits, runs of anything else
    # one `-`, none at either end (`EHER (mu = 0.5)` -> `eher-mu-0-5`).
    out, dash = [], False
    for char in name:
        if char.isascii() and char.isalnum():
            if dash and out:
                out.append("-")
            out.append(char.lower())
            dash = False
        else:
            dash = True
    return "".join(out)


def _load_run(folder: Path, pandas: bool) -> Run:
    text = (folder / "config.toml").read_text()
    columns, rows = _read_csv(folder / "seeds.csv")
    success_columns, success = _read_csv(folder / "success.csv")
    return Run(
        folder=folder,
        kind="run",
        status=_status(folder),
        config=_parse_toml(text, folder / "config.toml"),
        config_toml=text,
        summary=_summary(folder),
        seeds=_table(columns, rows, pandas),
        success=_table(success_columns, success, pandas),
    )


def _variant_folders(folder: Path, config: dict[str, Any], summary: dict[str, Any] | None) -> list[str]:
    names = [variant.get("name", "") for variant in config.get("variants", [])]
    if not names and summary is not None:
        names = [variant.get("name", "") for variant in summary.get("variants", [])]
    slugs = [_slug(name) for name in names if name]
    if not slugs:
        # No names to go by: every sub-folder that is a run, in name order.
        slugs = sorted(p.name for p in folder.iterdir() if (p / "config.toml").is_file())
    return slugs


def _load_experiment(folder: Path, pandas: bool) -> Run:
    text = (folder / "experiment.toml").read_text()
    config = _parse_toml(text, folder / "experiment.toml")
    summary = _summary(folder)
    variants: dict[str, Run] = {}
    seed_columns: list[str] = ["variant"]
    seed_rows: list[dict[str, Any]] = []
    for name in _variant_folders(folder, config, summary):
        sub = folder / name
        if not (sub / "config.toml").is_file():
            continue
        run = _load_run(sub, pandas=False)
        columns, _ = _read_csv(sub / "seeds.csv")
        seed_columns += [column for column in columns if column not in seed_columns]
        seed_rows += [{"variant": name, **row} for row in run.seeds]
        if pandas:
            run.seeds = _table(columns, run.seeds, True)
            run.success = _table(list(run.success[0]) if run.success else [], run.success, True)
        variants[name] = run
    success_columns, success = _read_csv(folder / "success.csv")
    return Run(
        folder=folder,
        kind="experiment",
        status=_status(folder),
        config=config,
        config_toml=text,
        summary=summary,
        seeds=_table(seed_columns, seed_rows, pandas),
        success=_table(success_columns, success, pandas),
        variants=variants,
    )


def load_run(folder: str | os.PathLike, *, pandas: bool | None = None) -> Run:
    """Reads a run folder or an experiment folder (``igoal train --out DIR``).

    Args:
        folder: the folder: it holds ``config.toml`` (a run) or ``experiment.toml`` (an
            experiment). A run that is still going, or was stopped, reads too: its
            ``status`` says so and ``summary`` is None.
        pandas: ``True`` for DataFrames (an ImportError naming ``igoal[pandas]`` without
            pandas), ``False`` for lists of dicts; by default DataFrames when pandas is
            installed, else lists with a warning.

    Returns:
        a ``Run``: ``status``, ``config``, ``summary``, the tables ``seeds`` and
        ``success``, and for an experiment ``variants`` (folder name to ``Run``).
    """
    path = Path(folder).resolve()
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder; pass a run or experiment folder")
    use_pandas = want_pandas(pandas, "load_run")
    if (path / "experiment.toml").is_file():
        return _load_experiment(path, use_pandas)
    if (path / "config.toml").is_file():
        return _load_run(path, use_pandas)
    if (path / "sweep.sqlite").is_file():
        raise ValueError(f"{path} is a sweep's folder: read it with igoal.load_sweep")
    raise ValueError(
        f"{path} holds no run (config.toml) and no experiment (experiment.toml); pass the "
        "folder given to `igoal train --out` or `igoal.train(..., out=...)`"
    )
