#!/usr/bin/env bash
# Set up .venv and run the main job: describe the shipped clips, then render the built-in
# soccer-kick scene off-screen to out/kick.png and out/kick.gif.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh viewer
.venv/bin/python -m torchhoi info
exec .venv/bin/python -m torchhoi render kick --out "${1:-out}" --gif
