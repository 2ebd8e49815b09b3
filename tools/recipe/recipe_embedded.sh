#!/usr/bin/env bash
# The exact recipe of the embedded GANHead checkpoint (pipeline/model/data/ganhead_small.safetensors).
#
#   bash tools/recipe/recipe_embedded.sh [WORK]        (default WORK=/tmp/recipe_run)
#
# 1. synthetic dataset: 24 identities x 4 expressions (seed 0, 112 voxels per bust side, OBJ with a 512²
#    texture so the face colours stay sharp, part labels per vertex)
# 2. prepare: 30,000 near-surface + 30,000 uniform occupancy points and 30,000 surface samples per scan
# 3. stage 1: anchored preset (G as a residual over the head model's template, a part head), 600 steps x 4 scans (2000 + 250 points each, 40 % of the near-surface ones on
#    the face), model frame fitted to the busts (--frame data: their shoulders are wider than the reference
#    frame's [-1, 1]^3), Broyden from the LBS estimate of the inverse Jacobian with at most 15 steps, 2 torch
#    threads; then C alone is refined for 800 steps on canonical-space pseudo-GT (--refine-bases,
#    pipeline/training/bases_refine.py) into WORK/run/stage1_bases/
# 4. stage 2: the face-texture model (masked PCA of the scans unwrapped into the face atlas) is fitted in
#    closed form, then 300 steps x 4 scans (2000 surface points each, 40 % on the face), from the refined stage 1
# 5. export the inference checkpoint (no optimiser state) to WORK/ganhead_small.safetensors, and sample a
#    contact sheet (canonical and jaw-open views) to WORK/samples_sheet.png
#
# Sized for ~80 minutes on 2 CPU cores. Re-running continues where it stopped: the dataset and
# cache are reused, and a stage with a checkpoint is resumed (exactly, see pipeline/training/trainer.py).
# Progress: tail -f the log; WORK/run/stage<k>/losses.png; WORK/DONE appears at the end.
set -euo pipefail

WORK="${1:-/tmp/recipe_run}"
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"  # tools/recipe/ → the repository root
cd "$REPO"
export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
mkdir -p "$WORK"

# The recipe's values; the environment may override them only for a smoke test of this script.
IDENTITIES="${IDENTITIES:-24}"
EXPRESSIONS="${EXPRESSIONS:-4}"
POINTS="${POINTS:-30000}"
STAGE1_STEPS="${STAGE1_STEPS:-600}"
STAGE2_STEPS="${STAGE2_STEPS:-300}"
REFINE_STEPS="${REFINE_STEPS:-0}"
PRESET="${PRESET:-anchored}"
# Stage 1 starts from the networks of the previous embedded checkpoint (small preset; its G, D, C and
# T, in its model frame; pipeline/training/warm_start.py); empty = from scratch.
WARM="${WARM-tools/recipe/warm_start_small.safetensors}"
SEED=42
BATCH=4
THREADS="${THREADS:-2}"

# The ganhead commands, composed from their modules (identical to `ganhead ...` once registered). A file,
# not stdin, because prepare's worker processes re-import the main module.
cat > "$WORK/ganhead_cli.py" <<'PY'
import sys

import typer

from pipeline.cli import data, sample, train
from pipeline.errors import UserError, WorkFailed


def main() -> int:
    root = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    root.callback()(lambda: None)
    root.add_typer(data.app, name="data")
    root.add_typer(train.app)
    root.add_typer(sample.app)
    try:
        root(args=sys.argv[1:], standalone_mode=False)
    except (UserError, WorkFailed) as err:
        print(f"error: {err.message}", file=sys.stderr)
        return err.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
PY
ganhead() { python "$WORK/ganhead_cli.py" "$@"; }

stamp() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$WORK/recipe_times.txt"; }

stamp "recipe start: $REPO -> $WORK"
if [ ! -f "$WORK/data/index.csv" ]; then
  stamp "synth $IDENTITIES identities x $EXPRESSIONS expressions"
  ganhead data synth --identities "$IDENTITIES" --expressions "$EXPRESSIONS" --seed 0 --resolution 112 \
    --format obj --texture-size 512 --workers 2 --out "$WORK/data" || stamp "synth: some scans failed (listed above); training on the others"
fi
stamp "prepare"
ganhead data prepare "$WORK/data" --out "$WORK/cache" --points "$POINTS" --workers 2 --seed 0 \
  || stamp "prepare: some scans were skipped (see $WORK/cache/report.json); training on the others"

resume_flag() { [ -f "$WORK/run/stage$1/last.safetensors" ] && echo "--resume" || true; }
refine_flag() { [ "$REFINE_STEPS" -gt 0 ] && [ ! -f "$WORK/run/stage1_bases/last.safetensors" ] && echo "--refine-bases $REFINE_STEPS" || true; }
warm_flag() { [ -n "$WARM" ] && [ ! -f "$WORK/run/stage1/last.safetensors" ] && echo "--warm-start $WARM" || true; }

stamp "stage 1: $STAGE1_STEPS steps, then $REFINE_STEPS steps of C refinement"
ganhead train --data "$WORK/cache" --stage 1 --preset "$PRESET" --out "$WORK/run" --steps "$STAGE1_STEPS" \
  --seed "$SEED" --batch-size "$BATCH" --frame data --lbs-jacobian --broyden-steps 15 \
  --checkpoint-every 50 --threads "$THREADS" $(resume_flag 1) $(refine_flag) $(warm_flag)

stamp "stage 2: $STAGE2_STEPS steps"
ganhead train --data "$WORK/cache" --stage 2 --preset "$PRESET" --out "$WORK/run" --steps "$STAGE2_STEPS" \
  --seed "$SEED" --batch-size "$BATCH" --checkpoint-every 50 --threads "$THREADS" $(resume_flag 2)

stamp "export"
python - "$WORK" <<'PY'
import sys
from pathlib import Path

from pipeline.training.checkpoint import export_checkpoint

work = Path(sys.argv[1])
out = export_checkpoint(work / "run" / "stage2" / "last.safetensors", work / "ganhead_small.safetensors")
print(f"{out}: {out.stat().st_size / 2**20:.1f} MiB")
PY

stamp "sample sheet"
ganhead sample --count 8 --seed 0 --checkpoint "$WORK/ganhead_small.safetensors" --out "$WORK/samples" \
  --sheet "$WORK/samples_sheet.png" --resolution 80 --threads "$THREADS"
cp "$WORK/run/stage1/losses.png" "$WORK/losses_stage1.png"
[ -f "$WORK/run/stage1_bases/losses.png" ] && cp "$WORK/run/stage1_bases/losses.png" "$WORK/losses_bases.png"
cp "$WORK/run/stage2/losses.png" "$WORK/losses_stage2.png"
stamp "done"
touch "$WORK/DONE"
