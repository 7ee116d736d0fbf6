#!/usr/bin/env bash
# Python packages the interop tests use (independent clients of our
# protocols), installed into the project's cache. Idempotent; prints the
# directory to put on PYTHONPATH.
set -euo pipefail
dir="${POUR_CACHE:-$HOME/.cache/mpnet-pour}/python"
stamp="$dir/.installed-v1"
if [ ! -f "$stamp" ]; then
  mkdir -p "$dir"
  python3 -m pip install --quiet --disable-pip-version-check --no-deps --target "$dir" \
    "netft==2.0.1" >&2
  touch "$stamp"
fi
echo "$dir"
