#!/usr/bin/env bash
# Set up .venv and run the main job: describe the shipped motion-capture clips.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup_env.sh
exec .venv/bin/python -m torchhoi info "$@"
