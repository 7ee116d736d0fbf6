#!/usr/bin/env bash
# Debian packages, installed only where missing. `build` (the default):
# what compiling the workspace needs, ALSA's headers for the microphone
# agent (cpal) and pkg-config to find them; the demo needs nothing more.
# `test`: also Chromium and its WebDriver for the dashboard's browser test,
# iproute2 and curl for the network-namespace test of a site.
set -euo pipefail
need=()
pkg-config --version > /dev/null 2>&1 || need+=(pkg-config)
pkg-config --exists alsa 2> /dev/null || need+=(libasound2-dev)
if [ "${1:-build}" = test ]; then
  command -v chromium > /dev/null || need+=(chromium)
  command -v chromedriver > /dev/null || need+=(chromium-driver)
  command -v ip > /dev/null || need+=(iproute2)
  command -v curl > /dev/null || need+=(curl)
fi
if [ ${#need[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "installing ${need[*]}" >&2
  $sudo apt-get update -q >&2 || true
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q "${need[@]}" >&2
fi
