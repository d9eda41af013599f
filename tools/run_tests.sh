#!/usr/bin/env bash
# Set up .venv with the test extras and run the default test suite (slow tests excluded), then the
# slow property-based module when no arguments are given.
# Extra arguments go to pytest. A run that collects no tests fails (pytest exit code 5).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh test
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
.venv/bin/python -m pytest -m "not slow" "$@"
# and the long runs: the property-based one (random scenes, edits and sessions: ~500 examples, ~4
# min), the sessions through the shipped prior (~10 min), juggling with two threads (~1 min)
if [ "$#" -eq 0 ]; then
    exec .venv/bin/python -m pytest -m slow
fi
