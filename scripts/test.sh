#!/usr/bin/env bash
# igoal's whole test suite, runnable on a fresh machine: sets up what the tests need (the
# Python venv for kernels/ when it exists, the igoal wheel from py/), then runs the Rust
# tests and the Python tests.
# Heavy runs are opt-in: IGOAL_HEAVY_TESTS=1 adds the ignored Rust tests.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -f kernels/setup_venv.sh ]; then
    bash kernels/setup_venv.sh
fi
# The Python package: builds the wheel into the same venv (IGOAL_TEST_RAY=1 adds Ray Tune,
# IGOAL_TEST_SB3=1 Stable-Baselines3 and PyTorch).
bash py/setup_venv.sh

nextest_args=(--no-fail-fast)
if [ "${IGOAL_HEAVY_TESTS:-0}" = "1" ]; then
    nextest_args+=(--run-ignored all)
fi
if cargo nextest --version >/dev/null 2>&1; then
    cargo nextest run "${nextest_args[@]}"
    # nextest does not run doctests.
    cargo test --doc
else
    echo "cargo-nextest not found; falling back to cargo test" >&2
    cargo test
fi

venv="${IGOAL_VENV:-$PWD/.venv}"
if [ -d kernels/tests ]; then
    "$venv/bin/python" -m pytest -q kernels/tests
fi
# The CLI binary the Rust tests built: py/tests/test_sweep.py runs a real sweep with it.
bin="${CARGO_TARGET_DIR:-$PWD/target}/debug/igoal"
if [ -z "${IGOAL_BIN:-}" ] && [ -x "$bin" ]; then
    export IGOAL_BIN="$bin"
fi
# -rs prints why a test was skipped (the Ray sweep is opt-in: IGOAL_TEST_RAY=1; SB3's tests:
# IGOAL_TEST_SB3=1, which py/setup_venv.sh reads; the prebuilt wheel's: IGOAL_TEST_WHEEL=1
# after bash py/build_wheel.sh, as .ci/run does).
"$venv/bin/python" -m pytest -q -rs py/tests
