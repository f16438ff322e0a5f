#!/usr/bin/env bash
# Mimic development set-up: creates .venv with the exact pins in requirements.txt, builds models/,
# fetches the extension's wheels into wheels/ and creates .venv-bpy-only/ (for the extension-zip test).
# Usage: bash setup.sh   (Python 3.11; needs network access to PyPI only)
set -euo pipefail
cd "$(dirname "$0")"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required (bpy 4.5 wheels are cp311)"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -r requirements.txt
.venv/bin/python training/build_models.py
# The wheels the extension bundles (pinned by sha256, ~280 MB, cached in .cache/ext_wheels) -> ./wheels/
.venv/bin/python training/fetch_wheels.py
# A Python holding only bpy and its numpy (pins from requirements.txt): tests/test_extension_zip.py installs
# the built extension zip into it, so the zip's own onnxruntime/opencv wheels are the ones imported.
BPY_PINS="$(grep -E '^(bpy|numpy)==' requirements.txt | tr '\n' ' ')"
if ! .venv-bpy-only/bin/python -c 'import sys, importlib.metadata as m
sys.exit(any(f"{n}=={m.version(n)}" not in sys.argv[1].split() for n in ("bpy", "numpy")))' "$BPY_PINS" 2>/dev/null; then
  rm -rf .venv-bpy-only
  "$PY" -m venv .venv-bpy-only
  .venv-bpy-only/bin/python -m pip install -q $BPY_PINS
fi
echo "set-up done: run the tests with  .venv/bin/python -m pytest -q"
