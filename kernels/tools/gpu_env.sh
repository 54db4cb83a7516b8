# Sourced by kernels/tools/gpu_{population,reproduce,sweep}.sh on the device machine: JAX's
# flags (deterministic GPU ops, no preallocation), $OUT, the Python door of `.whl/gpu-py/`
# (kernels/tools/build_gpu_py.sh) on the device's CPython 3.12, and the machine, card,
# JAX and build appended to $OUT/env.txt.
export PYTHONUNBUFFERED=1 XLA_FLAGS="${XLA_FLAGS:---xla_gpu_deterministic_ops=true}"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
W=$PWD/.whl/gpu-py
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site $W/whl/*.whl 2>&1 | grep -v "already exists" | tail -2
export PYTHONPATH=/tmp/site:$W/pkg:$W/kernels
{
  date -u; echo "nproc $(nproc)"; echo "build: $(cat $W/commit)"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import sys, jax, igoal; print(sys.version.split()[0], 'jax', jax.__version__, jax.devices(), 'igoal', igoal.__version__)"
} 2>&1 | tee -a "$OUT/env.txt"
