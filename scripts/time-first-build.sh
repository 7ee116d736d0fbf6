#!/usr/bin/env bash
# What a newcomer waits for: a fresh clone of this repository's HEAD with an
# empty target directory, timed to the first dashboard of `make demo`
# (http://127.0.0.1:8080/ answers) and, with `test`, to the end of
# `make test`. The set-up caches (~/.cache/mpnet-pour: ONNX Runtime, Python
# clients, uPlot, Debian packages) are used as they are. Prints the figures
# the README records. Run it on an otherwise idle machine.
#   scripts/time-first-build.sh [demo|test|both]   (default: demo)
# FIRST_BUILD_TARGET=DIR builds into DIR (emptied first, kept afterwards), so
# the timed build can go on serving as the working target directory.
set -euo pipefail
what="${1:-demo}"
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"

# Ctrl-C for the demo, then a TERM if it has not ended within 20 s.
stop_demo() {
    local demo="$target/debug/pour-demo"
    pkill -INT -f "$demo" 2>/dev/null || return 0
    for _ in $(seq 20); do
        pgrep -f "$demo" > /dev/null || return 0
        sleep 1
    done
    pkill -TERM -f "$demo" 2>/dev/null || true
}
trap 'stop_demo; rm -rf "$work"' EXIT

target="${FIRST_BUILD_TARGET:-$work/target}"

fresh() {
    rm -rf "$work/clone" "$target"
    git clone -q "$repo" "$work/clone"
    export CARGO_TARGET_DIR="$target" CARGO_INCREMENTAL=0
}

time_demo() {
    fresh
    local start pid
    start=$(date +%s)
    (cd "$work/clone" && make demo > "$work/demo.log" 2>&1) &
    pid=$!
    until curl -sf -o /dev/null http://127.0.0.1:8080/; do
        sleep 2
        kill -0 "$pid" 2>/dev/null || { tail -20 "$work/demo.log"; echo "make demo exited" >&2; exit 1; }
    done
    echo "make demo: first dashboard after $(($(date +%s) - start)) s (fresh clone, empty target directory)"
    stop_demo
    wait "$pid" || true
}

time_test() {
    fresh
    local start rc=0
    start=$(date +%s)
    (cd "$work/clone" && make test > "$work/test.log" 2>&1) || rc=$?
    local passed
    passed=$(grep -E '^test result' "$work/test.log" | awk '{p += $4} END {print p + 0}')
    echo "make test: $(($(date +%s) - start)) s to the end, exit $rc, $passed tests passed (fresh clone, empty target directory)"
}

case "$what" in
    demo) time_demo ;;
    test) time_test ;;
    both) time_demo; time_test ;;
    *) echo "usage: $0 [demo|test|both]" >&2; exit 2 ;;
esac
