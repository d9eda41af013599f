#!/usr/bin/env bash
# Create (or update) the project's virtual environment in .venv with the given extras.
# Usage: bash tools/setup_env.sh [EXTRAS]   e.g. bash tools/setup_env.sh test
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$python" -m venv .venv
fi
spec="."
[ -n "$extras" ] && spec=".[$extras]"
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
    -c tools/constraints.txt torch==2.13.0
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
    -c tools/constraints.txt -e "$spec"
