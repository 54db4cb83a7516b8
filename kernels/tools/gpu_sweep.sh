#!/usr/bin/env bash
# `igoal sweep FILE` on the device machine, the population learner on its GPU or faer on its
# host cores, through the Python door (igoal.run_sweep) on the device's own CPython 3.12
# (the CLI links this box's CPython). Needs `.whl/gpu-py/` (kernels/tools/build_gpu_py.sh).
#
#   bash kernels/tools/gpu_sweep.sh CASE ...   # CASE: FILE:LEARNER[:JOBS], e.g. sweeps/her-easy-256.toml:jax
#
# Prints the card, JAX and the commit, then one RESULT line per case: the wall time and the
# outcome `igoal sweep --json` prints. Stores and trial folders go to /tmp/sweep-FILE-LEARNER
# there (a case run again resumes its store).
set -u
source "$(dirname "${BASH_SOURCE[0]}")/gpu_env.sh"
for case in "$@"; do
  IFS=: read -r file learner jobs <<< "$case"
  store="/tmp/sweep-$(basename "$file" .toml)-$learner"
  echo "=== $case start $(date -u +%T)"
  timeout -k 5 ${CASE_TIMEOUT:-280} python3 - "$PWD/$file" "$learner" "${jobs:-1}" "$store" <<'PY' 2>&1 | grep -v "^$" | tail -6 | tee -a "$OUT/sweep.txt"
import json, sys, time
import igoal
file, learner, jobs, out = sys.argv[1:]
started = time.perf_counter()
outcome = igoal.run_sweep(file, out, learner=learner, jobs=int(jobs))
wall = time.perf_counter() - started
trials, _ = igoal.load_sweep(out, pandas=False)
finals = sorted(t["median_final_success"] for t in trials if t["median_final_success"] is not None)
record = {"file": file, "learner": learner, "jobs": int(jobs), "wall_s": round(wall, 2),
          "trials": len(trials), "done": sum(t["status"] == "done" for t in trials),
          "final_success_quartiles": [finals[len(finals) // 4], finals[len(finals) // 2],
                                      finals[3 * len(finals) // 4]] if finals else None,
          "outcome_seconds": outcome.get("seconds")}
print("RESULT " + json.dumps(record), flush=True)
PY
  echo "=== $case rc=${PIPESTATUS[0]}" | tee -a "$OUT/sweep.txt"
done
