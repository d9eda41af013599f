#!/usr/bin/env bash
# Set up .venv and run the main job: edit the built-in scenes with their scripted sessions and
# write before/after GIFs, the edited motions (BVH), ball trajectories and out/report.json.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh viewer
exec .venv/bin/python -m torchhoi demo --out "${1:-out}"
