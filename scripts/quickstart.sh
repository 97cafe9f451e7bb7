#!/usr/bin/env bash
# A newcomer's first run, about 5 minutes on a 2-core CPU machine:
#   1. real results: every pretrained checkpoint in pretrained/ is evaluated on freshly generated scenes
#      (new seeds, never its training scenes): result files, decomposition PNGs and rerun recordings under
#      runs/quickstart/pretrained/, the measured FG-ARI / masked PSNR printed next to the committed
#      leaderboard's (leaderboard/results/);
#   2. a pipeline check: the seeded reconstruction protocol at the `smoke` preset (tiny models trained for
#      seconds on tiny generated datasets; its numbers say the pipeline runs, they are not results).
# Extra flags go to step 2, e.g.  scripts/quickstart.sh --preset cpu --seeds 3
# QUICKSTART_SCENES (default 16) sets the number of fresh scenes per checkpoint in step 1.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/bootstrap.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"
cd "$ROOT"
EVAL="$ROOT/.venv/bin/dlp3d-eval"
PRE=runs/quickstart/pretrained
PT_ROOT="${DLP3D_PRETRAINED:-$ROOT/pretrained}"  # where the checkpoints are (dlp3d-eval reads the same variable)

echo "==== 1/2  pretrained checkpoints on fresh scenes (real results) ===="
"$EVAL" pretrained list
have_pretrained=0
status=0
if compgen -G "$PT_ROOT/*/*/manifest.json" >/dev/null; then
  have_pretrained=1
  # a failure here is reported at the end; the pipeline check still runs
  "$EVAL" pretrained eval --all --scenes "${QUICKSTART_SCENES:-16}" --out "$PRE" --no-progress || status=$?
fi

echo
echo "==== 2/2  pipeline check: smoke protocol (seconds of training; NOT a result) ===="
"$EVAL" recon --dataset all --preset smoke --out runs/quickstart "$@" || status=$?

echo
echo "==== what to open ===="
echo "pipeline check (smoke, not a result): runs/quickstart/leaderboard/README.md and runs/quickstart/recordings/"
echo
if [[ "$have_pretrained" == "1" && -f "$PRE/summary.txt" ]]; then
  cat "$PRE/summary.txt"  # the real results: the table, the files to open, the rerun commands
else
  echo "no pretrained checkpoints in $PT_ROOT (dlp3d-eval pretrained pack adds one)"
fi
if [[ "$status" != "0" ]]; then
  echo "quickstart: a step failed (exit status $status); see the messages above"
fi
exit "$status"
