#!/usr/bin/env bash
# GPU check of the kernels on the device machine (Python 3.12 with JAX preinstalled, no
# mujoco/warp): installs the carried wheels, runs the warp agreement tests, then the
# warp/mjx/mujoco benchmarks, writing results under $OUT. Run from the repo root after the
# wheel bundle pieces (p00 p01 p02 of .whl/bundle/gpu-wheels.tar, see BENCHMARKS.md) were
# copied to /tmp/igoal-whl. Usage: bash kernels/tools/gpu_check.sh [quick]
set -u
OUT=${OUT:-/tmp/igoal-out}; mkdir -p "$OUT"
W=/tmp/igoal-whl
PY=python3
export NCCL_NVLS_ENABLE=0 TORCH_SYMM_MEM_DISABLE_MULTICAST=1 NVSHMEM_DISABLE_NVLS=1
if [ ! -f /tmp/igoal-py/.done ]; then
  cat $W/p00 $W/p01 $W/p02 > $W/all.tar && sha256sum $W/all.tar
  mkdir -p $W/x && tar xf $W/all.tar -C $W/x
  $PY -m pip install -q --no-deps --no-index --target /tmp/igoal-py $W/x/*.whl && touch /tmp/igoal-py/.done
fi
export PYTHONPATH=/tmp/igoal-py:$PWD/kernels
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
  $PY -c "import sys, mujoco, warp, jax, importlib.metadata as m; print(sys.version.split()[0], 'mujoco', mujoco.__version__, 'warp', warp.__version__, 'mujoco_warp', m.version('mujoco-warp'), 'mjx', m.version('mujoco-mjx'), 'jax', jax.__version__, jax.devices())"
} 2>&1 | grep -v "Failed to import" | tee "$OUT/env.txt"
IGOAL_TEST_GPU=1 timeout 400 $PY -m pytest -q -s -rs -p no:cacheprovider kernels/tests/test_backends.py -k warp 2>&1 \
  | grep -v "^Module \|Failed to import" | tail -40 | tee "$OUT/pytest_warp.txt"
B="timeout 200 $PY kernels/bench.py --json"
for N in 8192 65536; do $B --backend warp --envs $N --steps 100 2>&1 | grep '^{' | tee -a "$OUT/bench.jsonl"; done
$B --backend warp --envs 65536 --steps 50 --adversary 2>&1 | grep '^{' | tee -a "$OUT/bench.jsonl"
[ "${1:-}" = quick ] && exit 0
for N in 8192 65536; do for mode in loop fused; do
  $B --backend mjx --device gpu --envs $N --steps 20 --substep-mode $mode 2>&1 | grep '^{\|Error\|error' | tail -3 | tee -a "$OUT/bench.jsonl"
done; done
for N in 1024 8192; do $B --backend mujoco --envs $N --steps 20 2>&1 | grep '^{' | tee -a "$OUT/bench.jsonl"; done
