#!/usr/bin/env bash
# The learned backends on a CUDA machine, each beside its classical counterpart, on one small generated
# sequence: fps and per-stage time (the results JSON's timing) of `artistream run` with DeepLab hands,
# MobileSAM masks, CoTracker3 tracks, all three, and the classical path (skin hands, depth masks, LK);
# hand-mask IoU against the sequence's hand_masks/; tracks' 2-D error and visibility F1 against the
# generator's ground truth (`artistream bench frontend eval`).
#
#   scripts/gpu_check.sh HANDS.ckpt MOBILE_SAM.pt SCALED_ONLINE.pth [OUT]
#   HANDS_CHECKPOINT=... SAM_CHECKPOINT=... COTRACKER_CHECKPOINT=... scripts/gpu_check.sh
#
# Environment: OUT (out/gpu_check), FRAMES (300), SIZE (640x480), PY (.venv/bin/python, else python3),
# BACKENDS (deeplab mobilesam cotracker3: the learned ones to check), EXTRA (overrides added to every
# run), DEVICE (cuda; cpu only to try the script itself: slow, use a tiny SIZE and few BACKENDS).
# Exit status 2, before any work, without CUDA, a checkpoint or a package (artistream doctor says which).
set -euo pipefail
cd "$(dirname "$0")/.."
HANDS=${1:-${HANDS_CHECKPOINT:-}}
SAM=${2:-${SAM_CHECKPOINT:-}}
COT=${3:-${COTRACKER_CHECKPOINT:-}}
OUT=${4:-${OUT:-out/gpu_check}}
FRAMES=${FRAMES:-300}
SIZE=${SIZE:-640x480}
BACKENDS=${BACKENDS:-deeplab mobilesam cotracker3}
DEVICE=${DEVICE:-cuda}
read -r -a EXTRA <<< "${EXTRA:-}"
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
AS=("$PY" -m streamer.cli)

die() { echo "gpu_check: $*" >&2; exit 2; }
has() { [[ " $BACKENDS " == *" $1 "* ]]; }

# -- fail fast: checkpoints, CUDA, packages -------------------------------------------------------
declare -A CKPT=([deeplab]=$HANDS [mobilesam]=$SAM [cotracker3]=$COT)
declare -A KEY=([deeplab]="hands.checkpoint" [mobilesam]="queries.sam_checkpoint" [cotracker3]="tracking.checkpoint")
declare -A SEL=([deeplab]="hands.detector=deeplab" [mobilesam]="queries.mask_source=mobilesam"
                [cotracker3]="tracking.backend=cotracker3")
LEARNED=(models.device="$DEVICE")
for b in $BACKENDS; do
  [ -n "${KEY[$b]:-}" ] || die "BACKENDS: unknown '$b' (deeplab mobilesam cotracker3)"
  [ -n "${CKPT[$b]}" ] || die "$b needs its checkpoint (${KEY[$b]}): give it as an argument or in the environment (see the header)"
  [ -f "${CKPT[$b]}" ] || die "$b: ${CKPT[$b]}: no such file"
  LEARNED+=("${SEL[$b]}" "${KEY[$b]}=${CKPT[$b]}")
done
if [ "$DEVICE" != cpu ]; then
  "$PY" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null \
    || die "torch sees no CUDA device here ($("$PY" -c 'import torch; print("torch", torch.__version__)' 2>&1 | tail -1))"
fi
"${AS[@]}" doctor "${LEARNED[@]}" "${EXTRA[@]}" || die "artistream doctor found the problem above"

# -- the sequence and the runs --------------------------------------------------------------------
SEQ=$OUT/kitchen_${SIZE}_${FRAMES}
mkdir -p "$OUT"
[ -d "$SEQ/hand_masks" ] || "${AS[@]}" -q synth "$SEQ" --frames "$FRAMES" --size "$SIZE" --seed 0
rm -f "$OUT"/run_*.json "$OUT"/eval_*.json  # an earlier check's figures would be printed as this one's
run() {  # NAME OVERRIDES...: one `artistream run`, its results JSON kept
  local name=$1; shift
  echo "gpu_check: run $name" >&2
  "${AS[@]}" -q run "$SEQ" --poses gt --rerun none --results "$OUT/run_$name.json" models.device="$DEVICE" "$@" \
    "${EXTRA[@]}" >&2
}
evaluate() {  # NAME [--hands H] OVERRIDES...: the front-end's tracks against ground truth
  local name=$1; shift
  echo "gpu_check: bench frontend eval $name" >&2
  "${AS[@]}" bench frontend eval "$SEQ" models.device="$DEVICE" "$@" "${EXTRA[@]}" > "$OUT/eval_$name.json"
}
run classical hands.detector=skin
evaluate lk
for b in $BACKENDS; do
  case $b in
    deeplab) run deeplab "${SEL[$b]}" "${KEY[$b]}=$HANDS" ;;
    *) run "$b" "${SEL[$b]}" "${KEY[$b]}=${CKPT[$b]}"; evaluate "$b" "${SEL[$b]}" "${KEY[$b]}=${CKPT[$b]}" ;;
  esac
done
hands=()
has deeplab && hands=(--hands deeplab)
run learned "${LEARNED[@]}"
evaluate learned "${hands[@]}" "${LEARNED[@]}"

# -- the figures ----------------------------------------------------------------------------------
"$PY" - "$OUT" "$SEQ" "$DEVICE" "${HANDS:-}" "$BACKENDS" <<'EOF'
import json, sys, time
from pathlib import Path

import numpy as np

out, seq, device, hands_ckpt, backends = Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5].split()
print(f"\n{seq}: fps of `artistream run` (whole pipeline) and per stage: median / p95 ms per frame "
      "(over all frames: stages that run on some frames only have a median of 0)")
for path in sorted(out.glob("run_*.json")):
    t = json.loads(path.read_text())["timing"]
    stages = "  ".join(f"{s} {v['median']:.1f}/{v['p95']:.1f}" for s, v in t["per_stage_ms"].items()
                       if s in ("hands", "queries", "tracking", "frontend", "frame"))
    print(f"  {path.stem[4:]:<11} {t['fps']:6.1f} fps  {stages}")

print("\nhand masks against hand_masks/ (IoU over the frames where either has hand pixels)")
from estimator.hands import SkinHands
from streamer.sources import open_source

src = open_source(seq)
detectors = {"skin": SkinHands()}
if "deeplab" in backends:
    from estimator.hands.deeplab import DeepLabHands
    detectors["deeplab"] = DeepLabHands(hands_ckpt, device, cpu_stride=1)
for name, det in detectors.items():
    inter = union = 0
    ious, wall = [], 0.0
    for i in range(len(src)):
        f = src[i]
        t0 = time.perf_counter()
        pred = det(f)
        wall += time.perf_counter() - t0
        gt = f.hand_mask
        u = int((gt | pred).sum())
        if u:
            i_ = int((gt & pred).sum())
            ious.append(i_ / u)
            inter, union = inter + i_, union + u
    print(f"  {name:<8} mean IoU {np.mean(ious):.3f}  pooled IoU {inter / max(union, 1):.3f}  "
          f"({len(ious)} frames, {len(src) / wall:.1f} fps)")

print("\ntracks against the generator's ground truth (bench frontend eval): median 2-D error of visible "
      "tracks, visibility F1 over segment / lifetime, cue recall")
for path in sorted(out.glob("eval_*.json")):
    s = json.loads(path.read_text())["summary"]
    v = s["visibility"]
    print(f"  {path.stem[5:]:<11} err {s['median_err_px']:.2f} px  F1 {v['segment']['f1']:.3f} / "
          f"{v['lifetime']['f1']:.3f}  recall {s['detection']['recall']:.2f}  ({s['segments']} segments)")
EOF
