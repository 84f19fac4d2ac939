#!/usr/bin/env bash
# Set up mitsuspray in ./.venv on a fresh Debian 12 machine (the README's first step).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python3 -c 'import venv, ensurepip' 2>/dev/null || ! command -v c++ >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && apt-get install -y -qq python3-venv python3-dev g++ >/dev/null
  else
    echo "need python3-venv, python3-dev and g++ (apt-get install python3-venv python3-dev g++)" >&2
    exit 1
  fi
fi
[ -d .venv ] || python3 -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
# Build the native Mie core and install mitsuspray with what the tests need.
python -m pip install -q -e ".[test]"
python -c "import mitsuspray.optics.mie, mitsuspray._llvm as l; print('mitsuspray ready; libLLVM', l.configure()[1])"
