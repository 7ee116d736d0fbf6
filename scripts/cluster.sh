#!/usr/bin/env bash
# A local cluster on one machine, as a real site runs on several: the Zenoh
# router (zenohd, deploy/zenoh/site-router.json5), inference workers sharing
# the cells, simulated cells as Zenoh clients, a gateway and the autopilot.
# Ctrl-C (or SIGTERM) stops every process and waits for them.
#
#   scripts/cluster.sh [--workers N] [--cells N] [--port P] [--http ADDR] [--no-autopilot]
#
# Logs go to target/cluster/*.log. Kill a worker (its pid is printed) to
# watch its cells move to the others (docs/deploy.md).
set -euo pipefail
cd "$(dirname "$0")/.."
workers=3 cells=6 port=7447 http=127.0.0.1:8080 autopilot=1
while [ $# -gt 0 ]; do
  case "$1" in
    --workers) workers="$2"; shift 2 ;;
    --cells) cells="$2"; shift 2 ;;
    --port) port="$2"; shift 2 ;;
    --http) http="$2"; shift 2 ;;
    --no-autopilot) autopilot=0; shift ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
export ORT_DYLIB_PATH="$(scripts/setup.sh)"
zenohd="$(scripts/setup-zenohd.sh)"
scripts/setup-ui.sh
cargo build --locked -p pour-edge -p pour-inference -p pour-web -p pour-demo --bins
target=$(cargo metadata --format-version 1 --no-deps |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
bin="$target/debug"
logs=target/cluster
mkdir -p "$logs"
router=tcp/127.0.0.1:$port
client=(--mode client --no-multicast-scouting --connect "$router")
pids=()
stopping=0
stop() {
  trap - EXIT INT TERM
  stopping=1
  echo "stopping ${#pids[@]} processes"
  # SIGINT first: the services shut down on Ctrl-C; then make sure.
  kill -INT "${pids[@]}" 2> /dev/null || true
  for _ in 1 2 3 4 5 6 7 8 9 10; do
    alive=0
    for p in "${pids[@]}"; do kill -0 "$p" 2> /dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.3
  done
  kill -KILL "${pids[@]}" 2> /dev/null || true
  wait 2> /dev/null || true
}
trap stop EXIT INT TERM
start() { # name, then the command
  local name="$1"; shift
  "$@" > "$logs/$name.log" 2>&1 & pids+=($!)
  printf '%-12s pid %-7s %s\n' "$name" "$!" "$logs/$name.log"
}

names=$(seq -s, -f 'c%g' 1 "$cells")
keys="$logs/command.keys"
rm -f "$keys"
"$bin/pour-edge" keygen --site lab --cells "$names" --out "$keys" > /dev/null
start zenohd "$zenohd" -c deploy/zenoh/site-router.json5 -l "$router"
sleep 1
for i in $(seq 1 "$workers"); do
  start "worker-$i" "$bin/pour-inference" "${client[@]}" --site lab --worker-id "w-$i" \
    --pour-log "$logs/pours-w-$i.db" --command-keys "$keys"
done
start cells "$bin/pour-edge" sim "${client[@]}" --site lab --cells "$names" \
  --containers 1,2,3,4,5,6,7,8,9 --noise ego --snr 5 --repeat-after 2 --command-keys "$keys"
start gateway "$bin/pour-web" "${client[@]}" --site lab --http "$http"
if [ "$autopilot" = 1 ]; then
  start autopilot "$bin/pour-demo" "${client[@]}" --site lab autopilot
fi
echo "cluster up: $workers workers, $cells cells; open http://$http/ (Ctrl-C stops)"
wait -n || true
if [ "$stopping" = 0 ]; then
  echo "a process ended; see $logs/ (stopping the others)"
fi
