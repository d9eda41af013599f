#!/usr/bin/env bash
# Set up .venv and run the main job: edit the built-in scenes with their scripted sessions and
# write per scene MP4s (after, and with the input as a ghost), GIF previews, contact timelines, the
# edited motions (BVH), the balls and events (CSV), the scene (NPZ), out/report.json and out/index.html.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_system_deps.sh
bash tools/setup_env.sh viewer
# one intra-op thread: an edit step's tensors are small, and a second thread costs more than it
# gives (the juggling session's step median 121 against 68-78 ms here); the renderer keeps its own
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec .venv/bin/python -m torchhoi demo --out "${1:-out}"
