#!/usr/bin/env bash
# The dashboard's JavaScript dependency (uPlot, from the npm registry, at the
# version package-lock.json pins). Idempotent.
set -euo pipefail
ui="$(cd "$(dirname "$0")/../web/ui" && pwd)"
if [ ! -f "$ui/node_modules/uplot/dist/uPlot.iife.min.js" ]; then
  npm ci --prefix "$ui" --no-audit --no-fund --loglevel=error >&2
fi
