#!/usr/bin/env bash
# Cross-play of an igoal-competent experiment's learned agents (claim 13 of the README's claims
# table): every final snapshot of the held-out agents and of both variants, evaluated greedily
# (`igoal eval`) against the random adversary, against itself, against the held-out pool (one
# drawn per episode, the experiment's test) and against each held-out agent alone, as CSV on
# stdout: `group,seed,adversary,episodes,successes,success_rate`.
#
#   scripts/cross-play.sh RUN_DIR [EPISODES]
#
# RUN_DIR is the folder `igoal train --preset igoal-competent-4x --out RUN_DIR` wrote (any
# experiment with a `held-out` stage and snapshots). EPISODES per pairing, default 1000, on the
# run's evaluation seed and the experiment's step limit. IGOAL=path/to/igoal picks the binary
# (default target/release/igoal). About 1 min on 2 cores for 18 agents.
set -euo pipefail
run="${1:?usage: scripts/cross-play.sh RUN_DIR [EPISODES]}"
episodes="${2:-1000}"
igoal="${IGOAL:-$(dirname "$0")/../target/release/igoal}"
held="$run/held-out/snapshots"
[ -d "$held" ] || { echo "cross-play: $held is missing: RUN_DIR must be an experiment with a held-out stage" >&2; exit 2; }
max_steps=$(sed -n 's/^max_steps = \([0-9]*\)$/\1/p' "$run/held-out/config.toml" | head -1)
limit=${max_steps:+--max-steps $max_steps}
echo "group,seed,adversary,episodes,successes,success_rate"
for group_dir in "$run"/*/; do
    group=$(basename "$group_dir")
    [ -d "$group_dir/snapshots" ] || continue
    for snapshot in "$group_dir"snapshots/seed-*.safetensors; do
        seed=$(basename "$snapshot" .safetensors); seed=${seed#seed-}
        opponents=(random "snapshot:$snapshot" "pool:$held")
        for member in "$held"/seed-*.safetensors; do opponents+=("snapshot:$member"); done
        for opponent in "${opponents[@]}"; do
            case "$opponent" in
                "snapshot:$snapshot") name=itself ;;
                "pool:$held") name=held-out-pool ;;
                snapshot:*) name="held-out-$(basename "${opponent#snapshot:}" .safetensors)" ;;
                *) name=$opponent ;;
            esac
            # shellcheck disable=SC2086
            "$igoal" eval "$snapshot" --adversary "$opponent" --episodes "$episodes" $limit --json |
                python3 -c 'import json, sys
d = json.load(sys.stdin)
print(",".join(sys.argv[1:4] + [str(d[k]) for k in ("episodes", "successes", "success_rate")]))' \
                    "$group" "$seed" "$name"
        done
    done
done
