"""igoal.train from Python: config forms, per-seed curves, the per-evaluation callback,
and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import tiny_config

import igoal


def test_train_returns_per_seed_curves_and_summary(tiny):
    result = igoal.train(tiny)
    assert set(result) == {"config", "summary", "seeds", "out"}
    assert result["out"] is None
    assert [seed["seed"] for seed in result["seeds"]] == [0, 1]
    for seed in result["seeds"]:
        np.testing.assert_array_equal(seed["steps"], [1000, 2000, 3000])
        for key in ("success_rate", "mean_success_length", "mean_td_error"):
            assert seed[key].shape == (3,) and seed[key].dtype == np.float64
        assert np.all((seed["success_rate"] >= 0) & (seed["success_rate"] <= 1))
        assert seed["env_steps"] == 3000 and seed["gradient_steps"] > 0
        assert seed["snapshot"] is None
    summary = result["summary"]
    assert summary["seeds"] == [0, 1]
    assert summary["final_success"] == [s["success_rate"][-1] for s in result["seeds"]]
    assert result["config"] == igoal.resolve_config(tiny)


def test_train_is_deterministic(tiny):
    first, second = igoal.train(tiny), igoal.train(tiny)
    for a, b in zip(first["seeds"], second["seeds"]):
        np.testing.assert_array_equal(a["success_rate"], b["success_rate"])
        np.testing.assert_array_equal(a["mean_td_error"], b["mean_td_error"])


def test_on_eval_sees_every_evaluation_as_it_happens(tiny):
    points = []
    result = igoal.train(tiny, on_eval=points.append)
    assert len(points) == 2 * 3
    for seed in result["seeds"]:
        mine = [p for p in points if p["seed"] == seed["seed"]]
        assert [p["step"] for p in mine] == [1000, 2000, 3000]
        np.testing.assert_array_equal([p["success_rate"] for p in mine], seed["success_rate"])


def test_an_exception_in_on_eval_stops_the_run_and_propagates():
    calls = []

    def stop(point):
        calls.append(point)
        raise KeyError("enough")

    config = tiny_config(seeds=1, steps=200_000)
    with pytest.raises(KeyError, match="enough"):
        igoal.train(config, on_eval=stop)
    assert len(calls) == 1


def test_config_forms_toml_text_path_and_preset(tmp_path, tiny):
    text = igoal.config_toml(tiny)
    assert 'env = "digitflip:4,2"' in text
    assert igoal.resolve_config(text) == igoal.resolve_config(tiny)
    path = tmp_path / "run.toml"
    path.write_text(text)
    assert igoal.resolve_config(path) == igoal.resolve_config(tiny)
    assert igoal.resolve_config(str(path)) == igoal.resolve_config(tiny)
    assert set(igoal.presets()) >= {"her-easy", "her-easy-4-2", "her-hard"}
    assert igoal.preset("her-hard")["env"] == "digitflip:9,4"
    result = igoal.train(text)
    assert len(result["seeds"]) == 2


def test_out_folder_holds_the_run(tmp_path, tiny):
    out = tmp_path / "run"
    result = igoal.train(tiny, out)
    assert result["out"] == out
    for name in ("config.toml", "seeds.csv", "success.csv", "summary.json"):
        assert (out / name).exists(), name
    assert json.loads((out / "summary.json").read_text())["seeds"] == [0, 1]
    for seed in result["seeds"]:
        assert seed["snapshot"].exists()
    with pytest.raises(ValueError, match="holds a complete run"):
        igoal.train(tiny, out)


def test_bad_configs_are_value_errors_naming_the_problem(tiny):
    with pytest.raises(ValueError, match="unknown field `learning_rat`"):
        igoal.train({**tiny, "dqn": {**tiny["dqn"], "learning_rat": 1e-3}})
    with pytest.raises(ValueError, match="seeds"):
        igoal.train({**tiny, "seeds": 0})
    with pytest.raises(ValueError, match="is not one of"):
        igoal.train("no-such-preset")
    with pytest.raises(ValueError, match="invalid env id"):
        igoal.train({**tiny, "env": "digitflip:0,3"})


def test_numpy_values_in_a_config_dict_are_accepted(tiny):
    config = {**tiny, "steps": np.int64(2000), "dqn": {**tiny["dqn"], "hidden": np.array([8])}}
    config["dqn"]["learning_rate"] = np.float32(1e-3)
    resolved = igoal.resolve_config(config)
    assert resolved["steps"] == 2000 and resolved["dqn"]["hidden"] == [8]
    assert resolved["dqn"]["learning_rate"] == pytest.approx(1e-3)


def test_train_runs_clevr_play_on_the_c_engine():
    """CLEVR-Play trains through the Python door, its kernels imported from this
    interpreter's sys.path; the same seed gives the same curve."""
    pytest.importorskip("igoal_kernels", reason="CLEVR-Play's kernels are not installed here")
    config = {
        "env": "clevr-play",
        "algo": "her",
        "seeds": 1,
        "steps": 1600,
        "num_envs": 16,
        "dqn": {"learning_starts": 800, "encoding": "raw", "hidden": [16]},
        "eval": {"interval": 800, "episodes": 10},
    }
    first, again = igoal.train(config), igoal.train(config)
    seed = first["seeds"][0]
    assert first["summary"]["env"] == "clevr-play"
    assert seed["env_steps"] == 1600 and seed["gradient_steps"] > 0
    assert list(seed["steps"]) == [800, 1600]
    assert np.all((seed["success_rate"] >= 0) & (seed["success_rate"] <= 1))
    np.testing.assert_array_equal(seed["success_rate"], again["seeds"][0]["success_rate"])
    np.testing.assert_array_equal(seed["mean_td_error"], again["seeds"][0]["mean_td_error"])
