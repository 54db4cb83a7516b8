#!/usr/bin/env bash
# Builds the igoal Python package (py/) once into a wheel that installs without a Rust
# toolchain, for CPython 3.11 on Linux x86-64 with AVX2:
#
#   bash py/build_wheel.sh      # -> py/dist/igoal-<version>-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl
#   pip install py/dist/igoal-*.whl            # on the target machine: no cargo, no rustc, no C compiler
#
# Portability:
# - glibc: linked against the glibc 2.17 symbol set through zig (maturin's `--zig`, zig from
#   PyPI's `ziglang` wheel), so the wheel is manylinux2014 (glibc >= 2.17: RHEL 7+, Debian 9+,
#   Ubuntu 18.04+) instead of this machine's glibc. Linked natively here (Debian 12, glibc
#   2.36) it would need glibc 2.35 (hypot) and be tagged manylinux_2_35. maturin's auditwheel
#   check then verifies the tag (symbol versions, and that the only libraries needed are
#   the manylinux policy's: the extension needs only libc, libm, libpthread, libdl and
#   ld-linux).
# - libpython: not linked. The extension depends on the root crate without `embed`
#   (py/Cargo.toml), and pyo3's `extension-module` leaves the Python symbols to the
#   interpreter that imports it, so any CPython 3.11 build loads it (static or shared
#   libpython: Debian's, pyenv's, python.org's, conda's).
# - CPU: built for x86-64-v3 (.cargo/config.toml: AVX2, FMA, BMI2; Intel Haswell, AMD Zen
#   or later). Wheel tags cannot say so: `import igoal` checks the CPU first and refuses an
#   older one with an ImportError naming what is missing, instead of crashing on an illegal
#   instruction.
# - Python: CPython 3.11 only (cp311 tag; pyo3 without abi3). For another version set
#   IGOAL_WHEEL_PYTHON to that interpreter and IGOAL_WHEEL_VENV to another build venv.
#
# Needs (on the build machine only): Rust >= 1.95 and the Python it builds for, with its
# venv module. The build tools (maturin, ziglang; py/requirements-wheel.txt) go into a venv
# of their own, ${IGOAL_WHEEL_VENV:-py/target/wheel-venv}, made once with that Python. Cargo's
# output goes to py/target/x86_64-unknown-linux-gnu (zig builds with an explicit --target, so
# nothing is shared with `maturin develop`'s py/target/release). IGOAL_WHEEL_NATIVE=1 links
# with this machine's C compiler instead of zig (a wheel for glibc >= this machine's, as
# tagged by maturin).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
# shellcheck source=../scripts/pyo3_python.sh
source "$repo/scripts/pyo3_python.sh"
py="${IGOAL_WHEEL_PYTHON:-$(pyo3_python)}"
venv="${IGOAL_WHEEL_VENV:-$here/target/wheel-venv}"
# The wheel is built for the build venv's interpreter, which is $py's version.
check_venv_python "$venv" "$py" "$(python_version "$py")" "build_wheel"
dist="$here/dist"

if [ -n "${RUSTFLAGS:-}${CARGO_ENCODED_RUSTFLAGS:-}" ]; then
  echo "build_wheel: RUSTFLAGS is set; it would replace .cargo/config.toml's" \
    "target-cpu=x86-64-v3, which the wheel is documented to need. Unset RUSTFLAGS and" \
    "CARGO_ENCODED_RUSTFLAGS and rerun." >&2
  exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
  echo "build_wheel: creating the build venv $venv with $py"
  "$py" -m venv "$venv"
fi
want="$(sha256sum < "$here/requirements-wheel.txt" | cut -d' ' -f1)"
stamp="$venv/.igoal-wheel-stamp"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$here/requirements-wheel.txt"
  echo "$want" > "$stamp"
fi

args=(build --release --out "$dist" --interpreter "$venv/bin/python")
if [ "${IGOAL_WHEEL_NATIVE:-0}" = "1" ]; then
  # maturin picks the oldest manylinux tag the linked symbols allow, and fails if none does.
  args+=(--auditwheel check)
else
  args+=(--zig --compatibility manylinux2014 --auditwheel check)
fi
mkdir -p "$dist"
cd "$here"
# The build venv's bin first: maturin finds zig there (`python -m ziglang`).
PATH="$venv/bin:$PATH" "$venv/bin/maturin" "${args[@]}"
ls -l "$dist"
