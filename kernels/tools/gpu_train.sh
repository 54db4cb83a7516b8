#!/usr/bin/env bash
# CLEVR-Play training on the GPU machine through the Python door (igoal.train): HER, one seed,
# backend mujoco (C engine, host cores) and mjx (GPU), at 16 envs (the paper's setup) and at
# 4096 envs with one update per 64 env steps. Needs, in .whl/ (git-ignored, carried): the
# Python 3.12 wheels of mujoco 4.0.1, mujoco-core, mujoco-mjx 3.17.0, trimesh, glfw, pyopengl,
# gymnasium, farama-notifications; .whl/pkg/igoal (python/igoal plus _native built for
# CPython 3.12 with PYO3_CONFIG_FILE); .whl/kernels (kernels/igoal_kernels and scene.xml).
# Usage there: bash kernels/tools/gpu_train.sh. Results: benches/runs/2026-12-15-gpu-train-mjx.md.
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
W=$PWD/.whl
T0=$(date +%s)
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site $W/*.whl 2>&1 | tee "$OUT/pip.log" | tail -3
export PYTHONPATH=/tmp/site:$W/pkg:$W/kernels
{
  date -u; echo "nproc $(nproc)"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  which python3; python3 --version
  python3 - <<'PY'
import jax, numpy, mujoco, gymnasium, importlib.metadata as md
print("jax", jax.__version__, jax.devices(), "numpy", numpy.__version__, "mujoco", mujoco.__version__,
      "mjx", md.version("mujoco-mjx"), "gymnasium", gymnasium.__version__)
import igoal, igoal_kernels
print("igoal", igoal.__version__, igoal._native.__file__, "igoal_kernels", igoal_kernels.__file__)
PY
  echo "setup seconds $(( $(date +%s) - T0 ))"
} 2>&1 | tee "$OUT/env.txt"
case_run() {  # backend case timeout
  local b=$1 c=$2 t=$3; local s=$(date +%s)
  echo "=== $b $c (timeout $t s) start $(date -u +%T)"
  timeout -k 5 $t python3 $PWD/kernels/tools/gpu_train_case.py $b $c "$OUT/$b-$c.json" ${4:-} 2>&1 | grep -v "^Failed to import warp\|^$"
  echo "=== $b $c rc=${PIPESTATUS[0]} wall $(( $(date +%s) - s )) s"
}
{
  case_run mujoco a 45
  case_run mjx a 130 --kernel-timing
  case_run mujoco b 80
  case_run mjx b 160 --kernel-timing
  echo "total $(( $(date +%s) - T0 )) s"
} 2>&1 | tee "$OUT/all.log"
