#!/usr/bin/env bash
# The population learner (`learner = "jax"`) on the device machine's GPU against faer on its
# host cores, through the Python door on the device's own CPython 3.12 (JAX with CUDA
# preinstalled there). Needs `.whl/gpu-py/` (built here by kernels/tools/build_gpu_py.sh,
# git-ignored, carried by `run`).
#
#   bash kernels/tools/gpu_population.sh [CASE ...]     # CASE: PRESET:LEARNER:SEEDS[:KEY=VALUE,...], default below
#
# Prints the card, JAX and the commit, then one RESULT line per case (wall time, median final
# success, medians and IQRs at every evaluation). Results: benches/runs/*-population-*.txt.
set -u
source "$(dirname "${BASH_SOURCE[0]}")/gpu_env.sh"
cases=("$@")
[ ${#cases[@]} -eq 0 ] && cases=(her-easy:jax:6 her-easy:faer:6 her-easy:jax:1 her-easy:jax:64 her-easy:jax:256)
for case in "${cases[@]}"; do
  IFS=: read -r preset learner seeds rest <<< "$case"
  start=$(date +%s)
  echo "=== $case start $(date -u +%T)"
  timeout -k 5 ${CASE_TIMEOUT:-280} python3 $PWD/kernels/tools/gpu_population_case.py \
    "$preset" "$learner" "$seeds" $rest 2>&1 | grep -v "^$" | tail -5 | tee -a "$OUT/population.txt"
  echo "=== $case rc=${PIPESTATUS[0]} wall $(( $(date +%s) - start )) s" | tee -a "$OUT/population.txt"
done
