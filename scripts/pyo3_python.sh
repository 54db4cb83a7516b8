# Sourced by kernels/setup_venv.sh and py/setup_venv.sh (bash): which Python the project
# venv is made with, and the check that an existing venv was made with it.
#
# The venv's interpreter must be the one pyo3 links into igoal (the `python` feature), since
# the embedded interpreter imports the kernels from the venv's lib/pythonX.Y/site-packages.
# pyo3 picks it at build time (pyo3-build-config's find_interpreter): $PYO3_PYTHON, else the
# active venv's ($VIRTUAL_ENV) or conda env's ($CONDA_PREFIX, when only one of the two is
# set), else the first of `python`, `python3` on PATH that is a Python 3. pyo3_python
# follows the same rule, so the venv and the build agree without anything written down.

# Prints the interpreter pyo3 builds against (a command name or a path); fails with a
# message when there is none.
pyo3_python() {
  if [ -n "${PYO3_PYTHON:-}" ]; then
    echo "$PYO3_PYTHON"
  elif [ -n "${VIRTUAL_ENV:-}" ] && [ -z "${CONDA_PREFIX:-}" ]; then
    echo "$VIRTUAL_ENV/bin/python"
  elif [ -n "${CONDA_PREFIX:-}" ] && [ -z "${VIRTUAL_ENV:-}" ]; then
    echo "$CONDA_PREFIX/bin/python"
  else
    local bin
    for bin in python python3; do
      if "$bin" --version 2>&1 | grep -q '^Python 3'; then
        echo "$bin"
        return 0
      fi
    done
    echo "no Python 3 found: neither PYO3_PYTHON nor \`python\` / \`python3\` on PATH" >&2
    return 1
  fi
}

# Prints MAJOR.MINOR of the interpreter $1; fails with a message when it does not run.
python_version() {
  "$1" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || {
    echo "'$1' does not run as Python" >&2
    return 1
  }
}

# Fails unless the venv $1, if it exists, runs the same MAJOR.MINOR as the interpreter $2
# (version $3). $4 names the calling script in messages.
check_venv_python() {
  local venv="$1" py="$2" want="$3" who="$4" have
  [ -x "$venv/bin/python" ] || return 0
  have="$(python_version "$venv/bin/python")" || {
    echo "$who: $venv/bin/python does not run; remove $venv and rerun" >&2
    return 1
  }
  if [ "$have" != "$want" ]; then
    echo "$who: the venv $venv runs Python $have, but pyo3 builds igoal against $py" \
      "(Python $want; PYO3_PYTHON, else python / python3 on PATH), whose embedded" \
      "interpreter could not import the venv's packages. Remove $venv and rerun, or set" \
      "PYO3_PYTHON to a Python $have for both the venv and cargo." >&2
    return 1
  fi
}
