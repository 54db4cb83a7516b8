"""One HER training run on clevr-play through igoal.train, backend and config from argv.

usage: python kernels/tools/gpu_train_case.py BACKEND CASE OUT_JSON [--kernel-timing]
  BACKEND: mujoco | mjx;  CASE: a (paper: 16 envs, 12000 steps) | b (4096 envs, wide)
         | a-tiny / b-tiny (local smoke tests)
Prints one JSON line starting with RESULT and writes it to OUT_JSON.
"""
import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CASES = {
    # (a) the paper's setup
    "a": dict(num_envs=16, steps=12_000, train_freq=1, learning_starts=None,
              interval=4_000, episodes=100),
    # (b) wide batch: 4096 envs, 99 lockstep steps, one update per 64 env steps
    "b": dict(num_envs=4096, steps=4096 * 99, train_freq=64, learning_starts=4096 * 8,
              interval=4096 * 33, episodes=100),
    "a-tiny": dict(num_envs=16, steps=480, train_freq=1, learning_starts=160,
                   interval=160, episodes=20),
    "b-tiny": dict(num_envs=256, steps=256 * 30, train_freq=64, learning_starts=256 * 5,
                   interval=256 * 10, episodes=20),
}


def jsonable(x):
    if isinstance(x, np.ndarray):
        return [None if (isinstance(v, float) and not np.isfinite(v)) else v for v in x.tolist()]
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def base_config(igoal, record):
    """The clevr-her preset, HER variant only, as a full config dict."""
    try:
        cfg = igoal.preset("clevr-her")
        record["preset_call"] = "ok"
        return cfg
    except Exception as e:  # an experiment of 3 variants is not one run config
        record["preset_call"] = f"{type(e).__name__}: {e}"
    text = (HERE.parents[1] / "presets" / "clevr-her.toml").read_text()
    text = text.split("[[variants]]", 1)[0]
    text = 'algo = "her"\n' + text
    record["config_source"] = "presets/clevr-her.toml without [[variants]], plus algo = \"her\""
    return igoal.resolve_config(text)


def main():
    backend, case, out_json = sys.argv[1], sys.argv[2], sys.argv[3]
    kernel_timing = "--kernel-timing" in sys.argv
    record = {"backend": backend, "case": case, "ok": False}
    t_import = time.perf_counter()
    import igoal
    record["import_seconds"] = time.perf_counter() - t_import
    record["igoal_native"] = igoal._native.__file__
    try:
        c = CASES[case]
        cfg = base_config(igoal, record)
        cfg["algo"] = "her"
        cfg["seeds"] = 1
        cfg["num_envs"] = c["num_envs"]
        cfg["steps"] = c["steps"]
        cfg["dqn"]["train_freq"] = c["train_freq"]
        if c["learning_starts"] is not None:
            cfg["dqn"]["learning_starts"] = c["learning_starts"]
        cfg["eval"]["interval"] = c["interval"]
        cfg["eval"]["episodes"] = c["episodes"]
        cfg["env_options"]["backend"] = backend
        cfg = igoal.resolve_config(cfg)  # validated, every field filled in
        record["config"] = cfg
        evals = []
        t0 = time.perf_counter()

        def on_eval(point):
            point = dict(point)
            point["wall"] = time.perf_counter() - t0
            evals.append(point)
            print("EVAL", json.dumps(jsonable(point)), flush=True)

        result = igoal.train(cfg, on_eval=on_eval)
        record["train_wall_seconds"] = time.perf_counter() - t0
        seed = result["seeds"][0]
        record["seed"] = jsonable({k: v for k, v in seed.items()})
        record["summary"] = jsonable(result["summary"])
        record["evals"] = jsonable(evals)
        es, gs, sec = seed["env_steps"], seed["gradient_steps"], seed["seconds"]
        record["env_steps_per_second"] = es / sec
        record["gradient_steps_per_second"] = gs / sec
        record["final_success"] = float(seed["success_rate"][-1]) if len(seed["success_rate"]) else None
        if len(evals) >= 2:
            # from the first evaluation's callback to the last one's: no compile of the
            # training kernel nor of the eval kernel (both ran before the first callback)
            d_steps = evals[-1]["step"] - evals[0]["step"]
            d_t = evals[-1]["wall"] - evals[0]["wall"]
            record["after_first_eval"] = {
                "env_steps": d_steps, "seconds": d_t,
                "env_steps_per_second": d_steps / d_t if d_t > 0 else None}
        record["ok"] = True
    except BaseException as e:  # noqa: BLE001
        record["error"] = f"{type(e).__name__}: {e}"
        record["traceback"] = traceback.format_exc()
    if kernel_timing and backend == "mjx":
        # The raw kernel at the training N, fresh instance: the first step (compile) and
        # the next 20 (steady), random agent actions from the demo layout.
        try:
            import igoal_kernels as ik
            n = CASES[case]["num_envs"]
            t = time.perf_counter()
            k = ik.make_kernel("mjx", n)
            t_make = time.perf_counter() - t
            q, v = ik.demo_state(n)
            rng = np.random.default_rng(0)
            a = rng.integers(0, ik.NUM_ACTIONS, n)
            t = time.perf_counter(); q1, v1 = k.step(q, v, a, None); t_first = time.perf_counter() - t
            times = []
            for _ in range(20):
                a = rng.integers(0, ik.NUM_ACTIONS, n)
                t = time.perf_counter(); q1, v1 = k.step(q1, v1, a, None); times.append(time.perf_counter() - t)
            record["raw_kernel"] = {"num_envs": n, "make_seconds": t_make,
                                    "first_step_seconds": t_first,
                                    "steady_step_ms_median": 1e3 * float(np.median(times)),
                                    "steady_env_steps_per_second": n / float(np.median(times))}
        except BaseException as e:  # noqa: BLE001
            record["raw_kernel"] = {"error": f"{type(e).__name__}: {e}"}
    line = json.dumps(jsonable(record))
    Path(out_json).write_text(line + "\n")
    print("RESULT", json.dumps({k: record.get(k) for k in (
        "backend", "case", "ok", "error", "env_steps_per_second", "gradient_steps_per_second",
        "final_success", "after_first_eval", "raw_kernel", "train_wall_seconds")}), flush=True)
    if "seed" in record:
        s = record["seed"]
        print("SEED", json.dumps({k: s.get(k) for k in (
            "env_steps", "episodes", "gradient_steps", "seconds", "steps", "success_rate")}), flush=True)


if __name__ == "__main__":
    main()
