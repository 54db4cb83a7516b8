#!/usr/bin/env bash
# Runs one criterion bench module and records the result with the machine, commit, load
# and date in benches/runs/DATE-MODULE.txt, so that every published figure says where it
# came from. Usage: benches/record.sh env_step
set -euo pipefail
cd "$(dirname "$0")/.."
module="${1:?usage: benches/record.sh MODULE (e.g. env_step)}"
out="benches/runs/$(date -u +%Y-%m-%d)-${module}.txt"
{
    echo "# cargo bench --bench benches -- ${module}"
    echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "commit: $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (dirty)')"
    echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores, $(free -g | awk '/Mem:/{print $2}') GiB"
    echo "rustc: $(rustc --version)"
    echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
    case "$module" in
        relabel_rank)
            echo "threads: 1 (Par::Seq)"
            echo "unit: td_errors: scored (transition, candidate goal) pairs; gemm_peak: multiply-adds" ;;
        learning)
            echo "threads: 1 (Par::Seq)"
            echo "unit: forward: rows; her_sample: transitions; dqn_update: gradient steps" ;;
        *)
            echo "threads: as in each benchmark's name (env_step: a parallel::Team per benchmark)"
            echo "unit: env-steps (one env of the batch advanced by one agent action, auto-reset included)" ;;
    esac
    echo
    cargo bench --bench benches -- "${module}" 2>&1 | grep -E '^(env_step|physics|relabel_rank:|[a-z_]+/)|time:|thrpt:' || true
    echo
    echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$out"
echo "recorded in $out"
