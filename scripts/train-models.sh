#!/usr/bin/env bash
# Retrains every committed model from scratch with the recipes of their model
# cards (models/*.md), exports each to ONNX next to it, then redraws Fig. 7.
# About 3 hours on two cores. Writes into OUT (default models/), so
#   OUT=/tmp/models scripts/train-models.sh mpnet apnet
# retrains two of them elsewhere.
#   POUR_DATA  where datasets live (default ~/.cache/mpnet-pour/data)
set -euo pipefail
source "$(dirname "$0")/release-tools.sh"
out="${OUT:-models}"
# name: kind noise steps dataset seed [more train flags]
declare -A recipe=(
    [mpnet]="mpnet paper 9000 train-full 3 --lr-floor 0.02 --long-factor 6 --long-column-share 0.3"
    [apnet]="apnet paper 9000 train 1"
    [ftnet]="ftnet paper 9000 train 1"
    [mpnet-star]="mpnet clean 9000 train 1"
    [apnet-star]="apnet clean 9000 train 1"
    [mpnet-wide]="mpnet wide 9000 train-full 2 --lr-floor 0.02 --long-factor 6 --long-column-share 0.3"
    [apnet-wide]="apnet wide 9000 train 1"
    [mpnet-widened]="mpnet paper 9000 train-full-widened 3 --lr-floor 0.02 --long-factor 6 --long-column-share 0.3"
)
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(mpnet apnet ftnet mpnet-star apnet-star mpnet-wide apnet-wide mpnet-widened)
mkdir -p "$out"
for name in "${names[@]}"; do
    [ -n "${recipe[$name]:-}" ] || { echo "unknown model $name (one of ${!recipe[*]})" >&2; exit 2; }
    read -r kind noise steps set seed flags <<<"${recipe[$name]}"
    dataset "$set"
    # shellcheck disable=SC2086 # the extra flags split into words
    "$bin/pour-model" train --data "$data/$set" --kind "$kind" --noise "$noise" \
        --steps "$steps" --seed "$seed" $flags --out "$out/$name.safetensors"
    "$bin/pour-model" export --model "$out/$name.safetensors" --out "$out/$name.onnx"
done
if [ "$out" = models ]; then scripts/figures.sh; fi
