#!/usr/bin/env bash
# The CLEVR-Play bridge on the device machine's GPU: igoal's Rust env and pyo3 bridge,
# built here as the `igoal` Python extension for the device's CPython 3.12, stepping the
# `warp` (and `mjx`) kernels, against the same kernels driven from a plain Python loop.
# Needs the wheel bundle pieces in /tmp/igoal-whl (see BENCHMARKS.md, "Reproducing") and
# /tmp/igoal-whl/gpu-py.tar.xz: `py/igoal` (python/igoal plus _native built with
# PYO3_CONFIG_FILE for CPython 3.12) and `whl/` (gymnasium, farama-notifications).
# Usage, from the repo root: bash kernels/tools/gpu_bridge.sh [quick]; IGOAL_PKG=DIR picks
# another build of the package under the tarball (a baseline, say).
set -u
OUT=${OUT:-/tmp/igoal-out}; mkdir -p "$OUT"
W=/tmp/igoal-whl
PY=python3
if [ ! -f /tmp/igoal-py/.done ]; then
  cat $W/p00 $W/p01 $W/p02 > $W/all.tar && sha256sum $W/all.tar
  mkdir -p $W/x && tar xf $W/all.tar -C $W/x && tar xJf $W/gpu-py.tar.xz -C $W/x
  $PY -m pip install -q --no-deps --no-index --target /tmp/igoal-py $W/x/*.whl $W/x/whl/*.whl \
    && touch /tmp/igoal-py/.done
fi
export PYTHONPATH=$W/x/${IGOAL_PKG:-py}:/tmp/igoal-py:$PWD/kernels PYTHONUNBUFFERED=1
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
  $PY -c "import sys, igoal, warp; print(sys.version.split()[0], 'igoal', igoal.__version__, igoal._native.__file__, 'warp', warp.__version__)"
} 2>&1 | grep -v "Failed to import" | tee "$OUT/env.txt"
T=$(nproc)
run() { timeout 300 $PY -c "import igoal, json; print(json.dumps($1))" 2>&1 | grep '^{\|Error\|error' | tail -3 | tee -a "$OUT/bridge.jsonl"; }
run "igoal.bench_physics('warp', 65536, 100, rounds=3, threads=$T)"
run "igoal.bench_physics('warp', 8192, 200, rounds=3, threads=$T)"
run "igoal.bench_env('clevr-play', 65536, 100, threads=$T, backend='warp')"
run "igoal.bench_env('clevr-play', 65536, 50, threads=$T, backend='warp', adversary='random')"
[ "${1:-}" = quick ] && exit 0
run "igoal.bench_physics('mjx', 8192, 20, rounds=2, threads=$T)"
