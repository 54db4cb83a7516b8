#!/usr/bin/env bash
# The step-limit ceiling table of docs/experiments.md: `igoal ceiling` on DigitFlip easy
# (5,3), medium (9,3) and hard (9,4) against no, the random, the competent and the worst-case
# adversary (the minimax value), at
# 1, 1.5, 2, 3 and 4 times the default step limit (rounded up), as a Markdown table.
# IGOAL=path/to/igoal picks the binary (default: target/release/igoal; build it with
# `cargo build --release`). About 6.5 CPU-minutes (1.1 GB of memory), most of it (9,4).
set -euo pipefail
cd "$(dirname "$0")/.."
igoal="${IGOAL:-target/release/igoal}"
multipliers="1,1.5,2,3,4"
for env in easy medium hard; do
    for adversary in none random competent worst; do
        "$igoal" ceiling "digitflip:$env" --adversary "$adversary" \
            --limit-multiplier "$multipliers" --json
    done
done | MULTIPLIERS="$multipliers" python3 -c '
import json, os, sys
text, decoder, rows = sys.stdin.read(), json.JSONDecoder(), []
multipliers = os.environ["MULTIPLIERS"].split(",")
position = 0
while True:
    while position < len(text) and text[position].isspace():
        position += 1
    if position == len(text):
        break
    ceilings, position = decoder.raw_decode(text, position)
    rows.extend(zip(multipliers, ceilings))
def number(value, digits=4):
    return "-" if value is None else f"{value:.{digits}f}"
print("| board | adversary | limit | optimum | its mean successful length | greedy | its mean successful length | method |")
print("|---|---|---|---|---|---|---|---|")
for multiplier, c in rows:
    greedy = number(c["greedy"])
    if c["greedy_ci95"]:
        greedy += " ({:.4f}-{:.4f})".format(*c["greedy_ci95"])
    cells = [c["env"][len("digitflip:"):], c["adversary"], multiplier + "x = " + str(c["max_steps"]),
             number(c["optimum"]), number(c["optimum_mean_length"], 1), greedy,
             number(c["greedy_mean_length"], 1), c["method"]]
    print("| " + " | ".join(cells) + " |")
'
