#!/usr/bin/env bash
# Runs the embedded demo for SECONDS (default 600) as a user would (`make
# demo`, its dashboard on DEMO_HTTP, default 127.0.0.1:18080), keeps the pour
# lines it prints, and scores them into docs/results/live-demo.md
# (scripts/demo-score.py): does the live loop agree with the experiments?
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-600}"
out=docs/results/live-demo
mkdir -p "$out"
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(scripts/setup.sh)}"
cargo build --locked -p pour-demo --bin pour-demo
bin="${CARGO_TARGET_DIR:-target}/debug/pour-demo"
timeout -s INT "$seconds" "$bin" --http "${DEMO_HTTP:-127.0.0.1:18080}" > "$out/pours.txt" || true
python3 scripts/demo-score.py "$out/pours.txt" "$seconds" > docs/results/live-demo.md
echo "wrote docs/results/live-demo.md"
