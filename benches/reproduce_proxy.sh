#!/usr/bin/env bash
# Proxy for `igoal reproduce digitflip`: one seed of each set's representative run, one
# thread, the pre-sparse binary and the sparse one alternated (2 rounds).
set -u
BASE=${BASE:?set BASE to the baseline igoal binary}
NEW=${NEW:-target/release/igoal}
cases=(
  "map-9-9|--preset her-easy --env digitflip:9,9 --steps 30000 --eval-interval 30000 --eval-episodes 1000"
  "map-6-5|--preset her-easy --env digitflip:6,5 --steps 30000 --eval-interval 30000 --eval-episodes 1000"
  "map-3-2|--preset her-easy --env digitflip:3,2 --steps 30000 --eval-interval 30000 --eval-episodes 1000"
  "mixin-eher|--preset her-easy --env digitflip:9,3 --algo eher --mu 0.5 --steps 40000"
  "mixin-her|--preset her-easy --env digitflip:9,3 --algo her --steps 40000"
  "eher-easy|--preset her-easy --algo eher --steps 40000"
  "igoal-easy|--preset her-easy --algo igoal --steps 40000"
)
for round in 1 2; do
  for case in "${cases[@]}"; do
    name=${case%%|*}; args=${case#*|}
    for bin in BASE NEW; do
      exe=${!bin}
      out=$(mktemp -d)
      start=$(date +%s.%N)
      $exe train $args --seeds 1 --threads 1 --out "$out/run" > /dev/null 2>&1 || echo "FAILED $name $bin"
      end=$(date +%s.%N)
      printf '%s %s round %s: %.2f s\n' "$name" "$bin" "$round" "$(echo "$end - $start" | bc)"
      rm -rf "$out"
    done
  done
done
