#!/usr/bin/env bash
# Debian packages the build and tests need: ALSA's headers for the
# microphone agent (cpal), pkg-config to find them, Chromium and its
# WebDriver for the dashboard's browser test, iproute2 and curl for the
# network-namespace test of a site. Installs only what is missing.
set -euo pipefail
need=()
pkg-config --version > /dev/null 2>&1 || need+=(pkg-config)
pkg-config --exists alsa 2> /dev/null || need+=(libasound2-dev)
command -v chromium > /dev/null || need+=(chromium)
command -v chromedriver > /dev/null || need+=(chromium-driver)
command -v ip > /dev/null || need+=(iproute2)
command -v curl > /dev/null || need+=(curl)
if [ ${#need[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "installing ${need[*]}" >&2
  $sudo apt-get update -q >&2 || true
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q "${need[@]}" >&2
fi
