#!/usr/bin/env bash
# The served estimator on the real recordings of data/real-audio (see its
# README): `pour-model track` on each clip, without F/T, then
# docs/results/real-audio.md with one plot per clip (docs/results/real-audio/).
# The clips come without their containers' geometry, so every clip is run
# for one assumed container (CONTAINER, default a cylinder 197 mm tall with a
# 31.5 mm rim, the one of the issue's kitchen recording): the resonance track
# is the clip's own; the air column is what it means in that container.
set -euo pipefail
source "$(dirname "$0")/release-tools.sh"
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(scripts/setup.sh)}"
out=docs/results/real-audio
mkdir -p "$out"
container="${CONTAINER:-$out/assumed-cylinder.json}"
[ -n "${CONTAINER:-}" ] || echo '{"height_mm": 197, "rim_radius_mm": 31.5}' > "$container"
for wav in data/real-audio/*.wav; do
    name=$(basename "$wav" .wav)
    "$bin/pour-model" track --audio "$wav" --container "$container" \
        --out "$out/$name.csv" --plot "$out/$name.png"
done
python3 scripts/real-audio-report.py "$out" "$container" > docs/results/real-audio.md
echo "wrote docs/results/real-audio.md"
