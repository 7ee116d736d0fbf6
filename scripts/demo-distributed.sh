#!/usr/bin/env bash
# The demo as separate processes, the distributed shape of a real site:
# the inference service (listening on loopback), the simulated cells' agent,
# the gateway and the autopilot operator, each its own process, all peers on
# tcp/127.0.0.1:7447 without multicast scouting. Ctrl-C stops them all.
# Extra arguments go to pour-edge sim (e.g. --noise none).
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(scripts/setup.sh)"
scripts/setup-ui.sh
cargo build --locked -p pour-edge -p pour-inference -p pour-web -p pour-demo --bins
target=$(cargo metadata --format-version 1 --no-deps |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
bin="$target/debug"
endpoint=tcp/127.0.0.1:7447
zenoh=(--no-multicast-scouting --mode peer)
pids=()
stop() { kill "${pids[@]}" 2> /dev/null || true; wait 2> /dev/null || true; rm -f "${keys:-}"; }
trap stop EXIT INT TERM

# A fresh command key per cell: only the service's commands move the robots.
keys=$(mktemp -u /tmp/pour-demo-XXXXXX.keys)
"$bin/pour-edge" keygen --site demo --cells c1,c2,c3,c6 --out "$keys" > /dev/null
"$bin/pour-inference" --site demo --listen "$endpoint" "${zenoh[@]}" --command-keys "$keys" & pids+=($!)
sleep 1
"$bin/pour-edge" sim --site demo --cells c1,c2,c3,c6 --containers 1,2,3,6 \
  --noise ego --snr 5 --repeat-after 3 --connect "$endpoint" "${zenoh[@]}" \
  --command-keys "$keys" "$@" & pids+=($!)
"$bin/pour-web" --site demo --http 127.0.0.1:8080 --connect "$endpoint" "${zenoh[@]}" & pids+=($!)
"$bin/pour-demo" --site demo --connect "$endpoint" "${zenoh[@]}" autopilot & pids+=($!)
echo "mpnet-pour demo as 4 processes (${pids[*]}): open http://127.0.0.1:8080/"
wait -n
