#!/usr/bin/env bash
# How the tracker's birth score for cars was chosen, on frames that are not the drive it is measured on: the 18
# real-val frames of 14 drives (tests/bench/real_val.sh), whose detections and labels are read as one-frame
# tracking sequences (a frame a sequence, an id a line), and scored by `voxeld eval-tracking` (the devkit) at each
# score threshold. MODA (1 - (FN + FP) / GT) is what a birth score trades: the best threshold keeps a detection
# exactly where it is more often a car than not. Usage: tests/bench/tracking_birth_score.sh [MODEL] [OUT]
set -euo pipefail
cd "$(dirname "$0")/../.."
MODEL=${1:-model/zoo/cpu_real_roi_pair.ckpt}
OUT=${2:-../runs/birth_score}
V=build/release/server/voxeld
bash tests/bench/real_val.sh "$MODEL" "$OUT/realval" > /dev/null
TREE=$OUT/realval/tree/training
# Object label lines -> tracking lines of sequence 0000, frame = the frame's position, id = the line's position.
to_tracking() {  # FILE FRAME [MIN_SCORE]
  awk -v f="$2" -v t="${3:--1}" 'NF >= 15 && (NF < 16 || $16 >= t) { id = ($1 == "DontCare") ? -1 : NR;
    printf "%d %d", f, id; for (i = 1; i <= NF; i++) printf " %s", $i; if (NF == 15) printf ""; print "" }' "$1"
}
mkdir -p "$OUT/gt"
: > "$OUT/gt/0000.txt"
n=0
for label in "$TREE"/label_2/*.txt; do
  to_tracking "$label" "$n" | awk '{ if (NF == 17) print; }' >> "$OUT/gt/0000.txt"
  n=$((n + 1))
done
printf '%-6s %8s %6s %6s %6s\n' score MODA TP FP FN
for t in 0.10 0.20 0.30 0.40 0.50 0.60 0.70 0.80 0.90; do
  mkdir -p "$OUT/det_$t"
  : > "$OUT/det_$t/0000.txt"
  i=0
  for label in "$TREE"/label_2/*.txt; do
    to_tracking "$OUT/realval/results/$(basename "$label")" "$i" "$t" >> "$OUT/det_$t/0000.txt" 2> /dev/null || true
    i=$((i + 1))
  done
  # The devkit's table: class MOTA MOTP MODA MODP recall prec MT ML IDS FRAG TP FP FN.
  $V eval-tracking --gt "$OUT/gt" --det "$OUT/det_$t" --classes Car --json "$OUT/det_$t.json" |
    awk -v t="$t" '$1 == "car" { printf "%-6s %8s %6s %6s %6s\n", t, $4, $12, $13, $14 }'
done
