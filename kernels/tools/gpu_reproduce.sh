#!/usr/bin/env bash
# `igoal reproduce SET` on the device machine, with the population learner on its GPU or
# faer on its host cores, through the Python door (igoal.reproduce) on the device's own
# CPython 3.12 (JAX with CUDA preinstalled there; the CLI links this box's CPython). Needs
# `.whl/gpu-py/` (built here by kernels/tools/build_gpu_py.sh, git-ignored, carried by `run`).
#
#   bash kernels/tools/gpu_reproduce.sh CASE ...     # CASE: SET:LEARNER[:smoke], e.g. her-hard:jax
#
# Prints the card, JAX and the commit, then one RESULT line per case (wall time and the sets'
# summaries, as `igoal reproduce --json` gives them). Runs write under /tmp/reproduce-CASE/ there (not brought back).
set -u
source "$(dirname "${BASH_SOURCE[0]}")/gpu_env.sh"
for case in "$@"; do
  IFS=: read -r set learner smoke <<< "$case"
  echo "=== $case start $(date -u +%T)"
  timeout -k 5 ${CASE_TIMEOUT:-280} python3 - "$set" "$learner" "${smoke:-}" "/tmp/reproduce-${case//:/-}" <<'PY' 2>&1 | grep -v "^$" | tail -8 | tee -a "$OUT/reproduce.txt"
import json, sys, time
import igoal
name, learner, smoke, out = sys.argv[1:]
started = time.perf_counter()
summaries = igoal.reproduce(name, out, smoke=smoke == "smoke", learner=learner)
record = {"set": name, "learner": learner, "smoke": smoke == "smoke",
          "wall_s": round(time.perf_counter() - started, 2), "summaries": summaries}
print("RESULT " + json.dumps(record), flush=True)
PY
  echo "=== $case rc=${PIPESTATUS[0]}" | tee -a "$OUT/reproduce.txt"
done
