#!/usr/bin/env bash
# Fetches what the project runs with but cannot build: ONNX Runtime's shared
# library, from the PyPI wheel onnxruntime==1.31.1 (ort 2.0.0-rc.15 targets
# ONNX Runtime 1.31). Idempotent; prints the library's path on stdout.
set -euo pipefail
version=1.31.1
cache="${POUR_CACHE:-$HOME/.cache/mpnet-pour}/onnxruntime-$version"
lib="$cache/libonnxruntime.so.$version"
if [ ! -f "$lib" ]; then
  mkdir -p "$cache/wheel"
  python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
    "onnxruntime==$version" -d "$cache/wheel" >&2
  python3 - "$cache" "$version" <<'PY'
import pathlib, sys, zipfile
cache, version = pathlib.Path(sys.argv[1]), sys.argv[2]
wheel = next((cache / "wheel").glob("onnxruntime-*.whl"))
with zipfile.ZipFile(wheel) as z:
    name = f"onnxruntime/capi/libonnxruntime.so.{version}"
    (cache / f"libonnxruntime.so.{version}").write_bytes(z.read(name))
PY
  rm -rf "$cache/wheel"
fi
echo "$lib"
