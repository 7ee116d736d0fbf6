#!/usr/bin/env bash
# Python packages the interop tests use (independent clients of our
# protocols), installed into the project's cache: the PyPI `netft` client,
# and eclipse-zenoh with protobuf (grpcio-tools compiles the project's .proto
# files for it), mcap with mcap-protobuf-support to read our recordings, and
# websockets for a Foxglove WebSocket client written from the protocol.
# Idempotent; prints the directory to put on PYTHONPATH.
set -euo pipefail
dir="${POUR_CACHE:-$HOME/.cache/mpnet-pour}/python"
stamp="$dir/.installed-v4"
if [ ! -f "$stamp" ]; then
  mkdir -p "$dir"
  python3 -m pip install --quiet --disable-pip-version-check --no-deps --target "$dir" \
    "netft==2.0.1" >&2
  python3 -m pip install --quiet --disable-pip-version-check --upgrade --target "$dir" \
    "eclipse-zenoh==1.10.2" "grpcio-tools==1.85.1" "protobuf==7.37.0" \
    "mcap==1.6.0" "mcap-protobuf-support==0.6.0" "websockets==17.4" >&2
  touch "$stamp"
fi
echo "$dir"
