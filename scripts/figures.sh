#!/usr/bin/env bash
# The paper's Fig. 7 from the committed models: generates the held-out pours
# (deterministic, seed 1) into the cache if they are not there yet, then
# writes docs/results/fig7.md, fig7a.png and fig7b.png.
#   POUR_DATA  where datasets live (default ~/.cache/mpnet-pour/data)
set -euo pipefail
cd "$(dirname "$0")/.."
data="${POUR_DATA:-$HOME/.cache/mpnet-pour/data}"
cargo=${CARGO:-cargo}
$cargo build --release --locked -p pour-sim -p pour-model
target=$($cargo metadata --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
bin="$target/release"
for recipe in heldout heldout-containers; do
    if [ ! -f "$data/$recipe/.complete" ]; then
        "$bin/pour-sim" generate --recipe "$recipe" --seed 1 --out "$data"
        touch "$data/$recipe/.complete"
    fi
done
"$bin/pour-model" figures --models models --heldout "$data/heldout" \
    --containers "$data/heldout-containers" --out docs/results
