#!/usr/bin/env bash
# The simulator checked against real sound: `pour-sim compare-real` measures
# the recordings of data/real-audio (see its README) and clean simulated
# pours into containers 1-3 with the same statistics (resonance salience,
# 3rd/5th harmonics, spectral tilt, clicks, broadband level), and writes
# docs/results/sim-vs-real.md with one spectrogram per clip in
# docs/results/sim-vs-real/; then the same against the widened acoustic
# randomisation (`--acoustics widened`, twelve pours into container 1: a
# seed draws the same parameters for every container, so twelve seeds make
# twelve draws of the randomisation) into
# docs/results/sim-vs-real-widened.md. Extra arguments go to both commands
# (see `pour-sim compare-real --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo=${CARGO:-cargo}
$cargo build --release --locked -p pour-sim-io
target=$($cargo metadata --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
"$target/release/pour-sim" compare-real --real data/real-audio \
    --report docs/results/sim-vs-real.md "$@"
"$target/release/pour-sim" compare-real --real data/real-audio --acoustics widened \
    --containers 1 --seeds 1,2,3,4,5,6,7,8,9,10,11,12 \
    --report docs/results/sim-vs-real-widened.md "$@"
