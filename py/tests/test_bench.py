"""``igoal.bench_env`` and ``igoal.bench_physics``: the Rust benchmarks in this interpreter."""

from __future__ import annotations

import importlib.util

import pytest

import igoal


def test_bench_env_reports_the_run():
    report = igoal.bench_env("digitflip:4,2", 64, 20, threads=2)
    assert report["env"] == "digitflip:4,2"
    assert (report["num_envs"], report["steps"], report["threads"]) == (64, 20, 2)
    assert report["seconds"] > 0
    assert report["env_steps_per_second"] == pytest.approx(64 * 20 / report["seconds"])
    # Same seed, same run: the episode checksum does not depend on the thread count.
    again = igoal.bench_env("digitflip:4,2", 64, 20, threads=1)
    assert again["episodes_finished"] == report["episodes_finished"]


def test_bench_env_with_an_adversary():
    report = igoal.bench_env("digitflip:4,2", 32, 10, adversary="competent")
    assert report["num_envs"] == 32


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(env_id="digitflip:0,2", num_envs=8, steps=5), "digitflip:0,2"),
        (dict(env_id="digitflip:4,2", num_envs=8, steps=0), "steps"),
        (dict(env_id="digitflip:4,2", num_envs=8, steps=5, threads=0), "threads"),
        (dict(env_id="digitflip:4,2", num_envs=8, steps=5, adversary="evil"), "evil"),
        (dict(env_id="digitflip:4,2", num_envs=8, steps=5, backend="warp"), "backend"),
    ],
)
def test_bench_env_bad_input_is_a_value_error(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        igoal.bench_env(**kwargs)


def test_bench_physics_bad_backend_is_a_value_error():
    with pytest.raises(ValueError, match="bullet"):
        igoal.bench_physics("bullet", 8, 1)


@pytest.mark.skipif(
    importlib.util.find_spec("igoal_kernels") is None,
    reason="the CLEVR-Play kernels (kernels/, `igoal setup`) are not installed in this venv",
)
def test_bench_physics_runs_the_bridge_in_this_interpreter():
    report = igoal.bench_physics("mujoco", 16, 2, rounds=1, threads=1)
    assert (report["backend"], report["num_envs"], report["rounds"]) == ("mujoco", 16, 1)
    assert report["raw_env_steps_per_second"] > 0 and report["bridge_env_steps_per_second"] > 0
    assert report["ratio"] == pytest.approx(
        report["bridge_env_steps_per_second"] / report["raw_env_steps_per_second"]
    )
