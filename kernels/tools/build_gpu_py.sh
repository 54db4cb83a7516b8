#!/usr/bin/env bash
# Builds, on this machine, what the device machine needs to run igoal's Python door on its own
# CPython 3.12 (which has JAX with CUDA preinstalled): the `igoal` extension compiled for 3.12
# through a PYO3_CONFIG_FILE (so no Python 3.12 is needed here; pyo3's `extension-module`
# links no libpython), the igoal package and the kernels beside it, and the pure-Python wheels igoal imports
# that the device lacks (gymnasium, farama-notifications, cloudpickle). Output: the
# git-ignored `.whl/gpu-py/` (about 10 MB), which `run` carries; kernels/tools/gpu_population.sh
# uses it there.
#
#   bash kernels/tools/build_gpu_py.sh
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="$repo/.whl/gpu-py"
target="$repo/py/target/py312"
mkdir -p "$target" "$out"
config="$target/pyo3-config-3.12.txt"
cat > "$config" <<'CFG'
implementation=CPython
version=3.12
shared=true
abi3=false
build_flags=
suppress_build_script_link_lines=false
pointer_width=64
CFG
if [ -n "${RUSTFLAGS:-}${CARGO_ENCODED_RUSTFLAGS:-}" ]; then
  echo "build_gpu_py: RUSTFLAGS would replace .cargo/config.toml's target-cpu=x86-64-v3; unset it" >&2
  exit 1
fi
(cd "$repo/py" && PYO3_CONFIG_FILE="$config" CARGO_TARGET_DIR="$target" \
  cargo build --release --quiet)
rm -rf "$out/pkg"
mkdir -p "$out/pkg"
cp -r "$repo/py/python/igoal" "$out/pkg/igoal"
find "$out/pkg" -name __pycache__ -prune -exec rm -rf {} +
# The developer build's own extension (maturin develop puts it there) is not for 3.12.
rm -f "$out/pkg/igoal/"_native.*.so
# Line tables off: 41 MB -> about 10 MB, within what `run` carries.
strip --strip-debug -o "$out/pkg/igoal/_native.cpython-312-x86_64-linux-gnu.so" \
  "$target/release/lib_native.so"
python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
  --python-version 3.12 --platform manylinux_2_28_x86_64 --dest "$out/whl" \
  "gymnasium>=1.1,<2" farama-notifications cloudpickle
# The kernels as of this build too (the population learner's JAX side), so the bundle is one
# commit's, whatever tree `run` carries beside it.
rm -rf "$out/kernels"
mkdir -p "$out/kernels"
cp -r "$repo/kernels/igoal_kernels" "$out/kernels/"
find "$out/kernels" -name __pycache__ -prune -exec rm -rf {} +
git -C "$repo" rev-parse --short HEAD > "$out/commit"
git -C "$repo" status --short --untracked-files=no | sed 's/^/modified: /' >> "$out/commit"
du -sh "$out"
