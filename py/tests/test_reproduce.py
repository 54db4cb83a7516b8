"""``igoal.reproduce``: the paper's experiment sets through the Python door, as ``igoal
reproduce --json`` runs and reports them (the comparison with the CLI runs the binary named
by ``IGOAL_BIN``, set by scripts/test.sh)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

import igoal


def without_times(summaries, out):
    """The summaries with their wall times dropped and folders relative to ``out``."""
    return [
        {**summary, "seconds": None, "folder": os.path.relpath(summary["folder"], out)}
        for summary in summaries
    ]


def test_reproduce_smoke_equals_the_cli_json(tmp_path):
    summaries = igoal.reproduce("her-hard", tmp_path / "door", smoke=True, threads=2)
    [summary] = summaries
    assert summary["name"] == "her-hard"
    [(preset, finals)] = summary["presets"]
    assert preset == "her-hard" and [name for name, _ in finals] == ["HER"]
    assert (tmp_path / "door/her-hard/her-hard/summary.json").is_file()
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    done = subprocess.run(
        [binary, "reproduce", "her-hard", "--smoke", "--threads", "2", "--json", "--out",
         str(tmp_path / "cli")],
        check=True, capture_output=True, text=True, timeout=300,
    )
    assert without_times(json.loads(done.stdout), tmp_path / "cli") == without_times(
        summaries, tmp_path / "door"
    )


def test_reproduce_with_the_jax_learner(tmp_path):
    pytest.importorskip("jax", reason="learner='jax' needs JAX in this interpreter")
    igoal.reproduce("her-hard", tmp_path, smoke=True, learner="jax", threads=2)
    config = (tmp_path / "her-hard/her-hard/config.toml").read_text()
    assert 'learner = "jax"' in config


def test_reproduce_names_bad_input(tmp_path):
    with pytest.raises(ValueError, match="learner"):
        igoal.reproduce("her-hard", tmp_path, smoke=True, learner="torch")
    with pytest.raises(ValueError, match="difficulty-map"):
        igoal.reproduce("everything", tmp_path, smoke=True)
