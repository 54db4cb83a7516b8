"""A small Ray Tune sweep over igoal's Double DQN + HER on DigitFlip(4,2).

    pip install 'igoal[tune]'          # or: pip install ./py 'ray[tune]'
    python py/examples/sweep.py --samples 8 --steps 20000

Every trial is one Rust training run; it reports the success rate at every evaluation,
so ASHA can stop poor trials early. On a laptop, each trial gets one CPU by default.
"""

from __future__ import annotations

import argparse
import tempfile

import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler

import igoal.tune


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=8, help="trials to run")
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per trial")
    parser.add_argument("--cpus", type=int, default=None, help="CPUs for the local Ray")
    parser.add_argument("--cpus-per-trial", type=int, default=1)
    parser.add_argument("--storage", default=None, help="results folder (default: a temp dir)")
    args = parser.parse_args()

    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    param_space = {
        "base": "her-easy-4-2",
        "seeds": 1,
        "steps": args.steps,
        "eval.interval": 2000,
        "eval.episodes": 100,
        "dqn.learning_rate": tune.loguniform(1e-4, 2e-3),
        "dqn.target_update_interval": tune.choice([500, 1000, 4000]),
        "dqn.hidden": tune.choice([[64], [64, 64]]),
    }
    tuner = tune.Tuner(
        tune.with_resources(igoal.tune.trainable, {"cpu": args.cpus_per_trial}),
        param_space=param_space,
        tune_config=tune.TuneConfig(
            metric="success_rate",
            mode="max",
            num_samples=args.samples,
            scheduler=ASHAScheduler(time_attr="step", max_t=args.steps, grace_period=4000),
        ),
        run_config=tune.RunConfig(
            name="igoal-sweep",
            storage_path=args.storage or tempfile.mkdtemp(prefix="igoal-sweep-"),
            verbose=1,
        ),
    )
    results = tuner.fit()
    best = results.get_best_result()
    print("best success rate:", best.metrics["success_rate"], "at step", best.metrics["step"])
    print("best config:", {k: v for k, v in best.config.items() if k.startswith("dqn.")})
    for result in results:
        print(
            f"  lr={result.config['dqn.learning_rate']:.2e} "
            f"target={result.config['dqn.target_update_interval']} "
            f"hidden={result.config['dqn.hidden']}: "
            f"success {result.metrics.get('success_rate')} at step {result.metrics.get('step')}"
        )
    ray.shutdown()


if __name__ == "__main__":
    main()
