#!/usr/bin/env bash
# The paper's Fig. 7 from the committed models: generates the held-out pours
# (deterministic, seed 1) into the cache if they are not there yet, then
# writes docs/results/fig7.md, fig7a.png and fig7b.png.
#   POUR_DATA  where datasets live (default ~/.cache/mpnet-pour/data)
set -euo pipefail
source "$(dirname "$0")/release-tools.sh"
dataset heldout
dataset heldout-containers
"$bin/pour-model" figures --models models --heldout "$data/heldout" \
    --containers "$data/heldout-containers" --out docs/results
