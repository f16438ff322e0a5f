#!/usr/bin/env bash
# Mimic development set-up: creates .venv with the exact pins in requirements.txt and builds models/.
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
echo "set-up done: run the tests with  .venv/bin/python -m pytest -q"
