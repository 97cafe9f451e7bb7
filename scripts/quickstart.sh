#!/usr/bin/env bash
# The main job on an embedded default: generates the local datasets and runs the seeded reconstruction
# protocol at the quick `smoke` preset, then regenerates the leaderboard from the result files.
# Override with e.g.  scripts/quickstart.sh --preset cpu --seeds 3
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/bootstrap.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"
cd "$ROOT"
exec "$ROOT/.venv/bin/dlp3d-eval" recon --dataset all --preset smoke --out runs/quickstart "$@"
