#!/usr/bin/env bash
# Builds the Zenoh router, zenohd, from crates.io at the version the code
# links (zenoh 1.10.2), into the project cache. Idempotent (a few minutes the
# first time: a release build of zenoh); prints the binary's path on stdout.
set -euo pipefail
version=1.10.2
root="${POUR_CACHE:-$HOME/.cache/mpnet-pour}/zenohd-$version"
bin="$root/bin/zenohd"
if [ ! -x "$bin" ]; then
  # Its own target directory: zenohd's lock file pins other versions than
  # the workspace's, and a shared one would rebuild both in turn.
  CARGO_TARGET_DIR="$root/build" cargo install --quiet --locked \
    --root "$root" "zenohd@$version" >&2
  rm -rf "$root/build"
fi
echo "$bin"
