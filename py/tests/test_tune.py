"""igoal.tune: Ray is an optional extra. The 2-trial sweep on a local Ray instance is
opt-in (IGOAL_TEST_RAY=1): Ray is about 535 MB installed (24 s to install here), and some
of our machines have had under 300 MB of free disk."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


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


@pytest.mark.skipif(
    os.environ.get("IGOAL_TEST_RAY") != "1",
    reason="the Ray Tune sweep is opt-in: IGOAL_TEST_RAY=1 (scripts/test.sh then installs ray[tune])",
)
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
    finally:
        ray.shutdown()
