#!/usr/bin/env bash
# igoal's whole test suite, runnable on a fresh machine: sets up what the tests need (the
# Python venv for kernels/ when it exists), then runs the Rust tests and the Python tests.
# Heavy runs are opt-in: IGOAL_HEAVY_TESTS=1 adds the ignored Rust tests.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -f kernels/setup_venv.sh ]; then
    bash kernels/setup_venv.sh
fi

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
