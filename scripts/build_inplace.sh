#!/usr/bin/env bash
# Build the native Mie core (mitsuspray._mie) with CMake into build/inplace and copy the
# extension next to the Python sources, so that `PYTHONPATH=<repo>` imports mitsuspray.optics.mie
# without installing.  Usage: bash scripts/build_inplace.sh [python]  (default: /work/venv
# python if present, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-${PYTHON:-}}"
if [ -z "$PY" ]; then
  if [ -x /work/venv/bin/python ]; then PY=/work/venv/bin/python; else PY=$(command -v python3); fi
fi
NB_DIR=$("$PY" -m nanobind --cmake_dir)
cmake -S . -B build/inplace -DCMAKE_BUILD_TYPE=Release -DPython_EXECUTABLE="$PY" \
      -Dnanobind_DIR="$NB_DIR" >/dev/null
cmake --build build/inplace -j "$(nproc)"
so=$(ls build/inplace/_mie*.so | head -n1)
# atomic replace: a running process keeps its mapped copy
cp "$so" "mitsuspray/.$(basename "$so").tmp"
mv -f "mitsuspray/.$(basename "$so").tmp" "mitsuspray/$(basename "$so")"
echo "built mitsuspray/$(basename "$so")"
