"""One population training run through igoal.train: a preset with `learner` and `seeds` set.

usage: python kernels/tools/gpu_population_case.py PRESET LEARNER SEEDS [KEY=VALUE ...]
  LEARNER: faer (seeds in parallel on the host's cores) | jax (the seeds as one population
  on JAX's default device). KEY=VALUE sets a config key, dotted for a table's
  (`eval.adversary=random`; ints parsed); several in one argument are comma-separated
  (`algo=eher,dqn.relabel.mu=0.5`), as kernels/tools/gpu_population.sh passes a case's.
Prints one line starting with RESULT: the wall time, the median final success and the
median success at every evaluation.
"""
import json
import sys
import time

import numpy as np

import igoal


def main():
    preset, learner, seeds, *sets = sys.argv[1:]
    config = igoal.preset(preset)
    config["seeds"] = int(seeds)
    if learner != "faer":  # the default, and a build before `learner` existed has no key
        config["learner"] = learner
    for item in (part for group in sets for part in group.split(",")):
        key, value = item.split("=", 1)
        *tables, leaf = key.split(".")
        table = config
        for name in tables:
            table = table.setdefault(name, {})
        table[leaf] = int(value) if value.lstrip("-").isdigit() else (float(value) if value.replace('.', '', 1).isdigit() else value)
    started = time.perf_counter()
    result = igoal.train(config)
    wall = time.perf_counter() - started
    curves = np.array([seed["success_rate"] for seed in result["seeds"]])
    steps = result["seeds"][0]["steps"]
    record = {
        "preset": preset,
        "learner": learner,
        "seeds": int(seeds),
        "sets": sets,
        "wall_s": round(wall, 2),
        "median_final_success": float(result["summary"]["median_final_success"]),
        "median_by_eval": {int(s): round(float(m), 4) for s, m in zip(steps, np.median(curves, axis=0))},
        "iqr_by_eval": {
            int(s): [round(float(a), 4), round(float(b), 4)]
            for s, a, b in zip(steps, np.percentile(curves, 25, axis=0), np.percentile(curves, 75, axis=0))
        },
    }
    print("RESULT " + json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
