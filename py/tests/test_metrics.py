"""A run's live metrics as their readers see them: the TensorBoard event file the ``igoal``
binary (named by ``IGOAL_BIN``, set by ``scripts/test.sh``) writes is read back with the
``tensorboard`` package's own ``EventAccumulator``, and its scalars must be the run's CSVs;
``metrics.jsonl`` must be ``seeds.csv`` line for line."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

METRICS = [
    "success_rate",
    "mean_success_length",
    "mean_td_error",
    "chosen_td_error",
    "candidate_td_error",
    "ranked_fraction",
]


def _binary() -> str:
    binary = os.environ.get("IGOAL_BIN")
    if not binary or not Path(binary).is_file():
        pytest.skip("IGOAL_BIN does not name the igoal binary (scripts/test.sh sets it)")
    return binary


def _f32(value: float) -> float:
    """What TensorBoard stores for a value: a 32-bit float."""
    return float(np.float32(value))


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("metrics") / "run"
    # HER on DigitFlip(4, 2), 3 seeds: TD errors undefined at the first evaluation, an odd
    # number of seeds for the median.
    command = [
        _binary(),
        "train",
        "--preset",
        "her-easy-4-2",
        "--seeds",
        "3",
        "--steps",
        "1200",
        "--num-envs",
        "4",
        "--eval-interval",
        "200",
        "--eval-episodes",
        "10",
        "--hidden",
        "16",
        "--set",
        "dqn.learning_starts=250",
        "--set",
        "dqn.buffer_size=2000",
        "--out",
        str(out),
    ]
    subprocess.run(command, check=True, capture_output=True)
    return out


def _seeds_csv(folder: Path) -> list[dict]:
    with (folder / "seeds.csv").open() as file:
        return [
            {key: (int(v) if key in ("seed", "step") else float(v)) for key, v in row.items()}
            for row in csv.DictReader(file)
        ]


def test_event_scalars_are_the_csvs(run_folder):
    files = sorted(run_folder.glob("events.out.tfevents.*"))
    assert len(files) == 1, files
    accumulator = EventAccumulator(str(run_folder), size_guidance={"scalars": 0})
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    rows = _seeds_csv(run_folder)
    assert len(rows) == 3 * 6
    for seed in (0, 1, 2):
        for metric in METRICS:
            want = [
                (row["step"], _f32(row[metric]))
                for row in rows
                if row["seed"] == seed and math.isfinite(row[metric])
            ]
            tag = f"{metric}/seed_{seed}"
            got = [(event.step, event.value) for event in accumulator.Scalars(tag)] if want else []
            assert got == want, tag
            assert (tag in tags) == bool(want)
    # The median over seeds is success.csv's, at every evaluation.
    with (run_folder / "success.csv").open() as file:
        curve = [(int(row["episode"]), _f32(float(row["median"]))) for row in csv.DictReader(file)]
    medians = [(event.step, event.value) for event in accumulator.Scalars("success_rate/median")]
    assert medians == curve and len(curve) == 6
    # training_td_error.csv's median where every seed has a TD error.
    with (run_folder / "training_td_error.csv").open() as file:
        td = [(int(row["episode"]), _f32(float(row["median"]))) for row in csv.DictReader(file)]
    got = [(event.step, event.value) for event in accumulator.Scalars("mean_td_error/median")]
    assert got == td and 0 < len(td) < 6


def test_metrics_lines_are_seeds_csv_with_wall_times(run_folder):
    lines = [json.loads(line) for line in (run_folder / "metrics.jsonl").read_text().splitlines()]
    rows = _seeds_csv(run_folder)
    assert len(lines) == len(rows)
    for line, row in zip(lines, rows):
        assert list(line) == ["seed", "step", *METRICS, "wall_time"]
        assert (line["seed"], line["step"]) == (row["seed"], row["step"])
        for metric in METRICS:
            if math.isnan(row[metric]):
                assert line[metric] is None
            else:
                assert line[metric] == row[metric]
    # The event file's wall times are the lines' (Unix seconds).
    accumulator = EventAccumulator(str(run_folder), size_guidance={"scalars": 0})
    accumulator.Reload()
    for seed in (0, 1, 2):
        events = accumulator.Scalars(f"success_rate/seed_{seed}")
        times = [line["wall_time"] for line in lines if line["seed"] == seed]
        assert [event.wall_time for event in events] == times
        assert times == sorted(times) and times[0] > 1.7e9
