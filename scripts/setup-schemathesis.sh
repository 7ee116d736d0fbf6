#!/usr/bin/env bash
# Schemathesis (PyPI), which fuzzes every HTTP route of the gateway from its
# served OpenAPI document (tests/tests/openapi_fuzz.rs), in a virtualenv of its
# own in the project's cache. Idempotent; prints the path of its executable.
set -euo pipefail
version=4.32.5
dir="${POUR_CACHE:-$HOME/.cache/mpnet-pour}/schemathesis-$version"
if [ ! -x "$dir/bin/schemathesis" ]; then
  rm -rf "$dir"
  python3 -m venv "$dir" >&2
  "$dir/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$version" >&2
fi
echo "$dir/bin/schemathesis"
