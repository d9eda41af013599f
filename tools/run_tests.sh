#!/usr/bin/env bash
# Set up .venv with the test extras and run the default test suite (slow tests excluded).
# Extra arguments go to pytest. A run that collects no tests fails (pytest exit code 5).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh test
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec .venv/bin/python -m pytest -m "not slow" "$@"
