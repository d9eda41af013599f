#!/usr/bin/env bash
# Set up .venv and run the main job: edit the built-in scenes with their scripted sessions and
# write per scene MP4s (after, and with the input as a ghost), GIF previews, contact timelines, the
# edited motions (BVH), the balls and events (CSV), the scene (NPZ), out/report.json and out/index.html.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh viewer
# (the demo takes one intra-op thread unless OMP_NUM_THREADS is set: torchhoi/cli.py)
exec .venv/bin/python -m torchhoi demo --out "${1:-out}"
