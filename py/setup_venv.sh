#!/usr/bin/env bash
# Builds the igoal Python package (py/) into the project venv, with what py/tests need.
#
#   py/setup_venv.sh            # pinned test requirements + `maturin develop --release`
#   IGOAL_TEST_RAY=1 py/setup_venv.sh   # also Ray Tune (py/requirements-tune.txt)
#   IGOAL_TEST_SB3=1 py/setup_venv.sh   # also Stable-Baselines3 + PyTorch (py/requirements-sb3.txt)
#
# Venv: ${IGOAL_VENV:-<repo>/.venv} (shared with kernels/setup_venv.sh). Python: the one
# pyo3 links into igoal (scripts/pyo3_python.sh: $PYO3_PYTHON, else python / python3 on
# PATH); an existing venv made with another Python version is an error. Idempotent: pip is
# skipped while a stamp of the requirement files matches, and cargo rebuilds the extension
# only when its sources changed.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
venv="${IGOAL_VENV:-$repo/.venv}"
# shellcheck source=../scripts/pyo3_python.sh
source "$repo/scripts/pyo3_python.sh"
py="$(pyo3_python)"
check_venv_python "$venv" "$py" "$(python_version "$py")" "setup_venv (py)"

if [ ! -x "$venv/bin/python" ]; then
  echo "setup_venv (py): creating $venv with $py"
  "$py" -m venv "$venv"
fi

requirements=("$here/requirements-test.txt")
if [ "${IGOAL_TEST_RAY:-0}" = "1" ]; then
  requirements+=("$here/requirements-tune.txt")
fi
if [ "${IGOAL_TEST_SB3:-0}" = "1" ]; then
  requirements+=("$here/requirements-sb3.txt")
fi
want="$(cat "${requirements[@]}" | sha256sum | cut -d' ' -f1)"
stamp="$venv/.igoal-py-stamp"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  args=()
  for file in "${requirements[@]}"; do args+=(-r "$file"); done
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${args[@]}"
  echo "$want" > "$stamp"
fi

# maturin builds py/ (its own cargo workspace, target dir py/target unless CARGO_TARGET_DIR
# says otherwise) and installs it into the venv as an editable package.
cd "$here"
VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" "$venv/bin/maturin" develop --release --quiet
"$venv/bin/python" -c "import igoal; print('setup_venv (py): igoal', igoal.__version__, 'from', igoal.__file__)"
