#!/usr/bin/env bash
# Create (or update) the igoal project venv with the CLEVR-Play physics kernels.
#
#   kernels/setup_venv.sh [--gpu] [--force]
#
# Venv location: ${IGOAL_VENV:-<repo>/.venv}. Python: the interpreter pyo3 links into igoal
# (scripts/pyo3_python.sh: $PYO3_PYTHON, else python / python3 on PATH); the kernels' pins
# are checked on Python 3.11. An existing venv made with another Python version is an error.
# Idempotent: a stamp file inside the venv records a hash of the requirements file(s),
# this script and the kernels' pyproject; when it matches, the script exits at once.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
venv="${IGOAL_VENV:-$repo/.venv}"
# shellcheck source=../scripts/pyo3_python.sh
source "$repo/scripts/pyo3_python.sh"
gpu=0
force=0
for arg in "$@"; do
  case "$arg" in
    --gpu) gpu=1 ;;
    --force) force=1 ;;
    -h|--help) sed -n 2,10p "$0"; exit 0 ;;
    *) echo "setup_venv: unknown argument '$arg' (expected --gpu, --force)" >&2; exit 2 ;;
  esac
done

req="$here/requirements-cpu.txt"
[ "$gpu" = 1 ] && req="$here/requirements-gpu.txt"

hash_inputs() {
  cat "$here/requirements-cpu.txt" "$here/setup_venv.sh" "$here/pyproject.toml"
  [ "$gpu" = 1 ] && cat "$here/requirements-gpu.txt"
  echo "gpu=$gpu venv=$venv"
}
want="$(hash_inputs | sha256sum | cut -d' ' -f1)"
stamp="$venv/.igoal-kernels-stamp"

py="$(pyo3_python)"
py_version="$(python_version "$py")"
check_venv_python "$venv" "$py" "$py_version" setup_venv

if [ "$force" = 0 ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] \
   && [ -x "$venv/bin/python" ]; then
  echo "setup_venv: $venv is up to date (stamp $want)"
  exit 0
fi

if [ "$py_version" != 3.11 ]; then
  echo "setup_venv: note: $py is Python $py_version; the kernels' pins" \
    "($(basename "$req")) are checked on Python 3.11 (set PYO3_PYTHON to one)" >&2
fi

if [ ! -x "$venv/bin/python" ]; then
  echo "setup_venv: creating venv at $venv with $($py --version 2>&1)"
  "$py" -m venv "$venv"
else
  echo "setup_venv: reusing venv at $venv"
fi

export PIP_DISABLE_PIP_VERSION_CHECK=1
echo "setup_venv: installing $(basename "$req") (this takes ~30 s on a fresh venv)"
"$venv/bin/python" -m pip install --progress-bar off -q -r "$req"
echo "setup_venv: installing the igoal_kernels package (editable) from $here"
"$venv/bin/python" -m pip install --progress-bar off -q --no-deps -e "$here"
echo "setup_venv: checking imports"
cd /
"$venv/bin/python" -c "import contextlib, io; contextlib.redirect_stdout(io.StringIO()).__enter__(); import mujoco, jax, mujoco.mjx; import sys; sys.stdout = sys.__stdout__; import igoal_kernels; print('setup_venv: mujoco', mujoco.__version__, 'jax', jax.__version__, 'igoal_kernels', igoal_kernels.__version__)"
if [ "$gpu" = 1 ]; then
  "$venv/bin/python" -c "import warp, mujoco_warp; print('setup_venv: warp', warp.__version__)"
fi
echo "$want" > "$stamp"
echo "setup_venv: done"
