#!/usr/bin/env bash
# Does a model trained with the global rotation augmentation see turned scenes better (issue 27's (d) -> (e))?
# SynthKITTI's roads run ahead of the sensor (heading N(0, 7 degrees)), as KITTI's drives do, so its val set cannot
# reward the rotation; this scores checkpoints on two held-out sets of the same seed: roads ahead (the default) and
# roads turned U[-TURN, TURN] degrees (`voxeld simulate --road-turn`), every frame of each.
#   [FRAMES=200] [SEED=4049] [TURN=45] [THREADS=2] tests/bench/turned_roads.sh OUT NAME=CHECKPOINT [NAME=CHECKPOINT ...]
# Prints one line a checkpoint: Car moderate 3D / BEV AP40 and mean frame IoU on each set, and the turned set's
# 3D AP40 less the straight one's. Ranking the checkpoints on the turned set against the straight one says whether
# the rotation buys invariance (it pays where scenes turn) or is broken (it does not pay there either).
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -lt 2 ]; then echo "usage: $0 OUT_DIR NAME=CHECKPOINT [NAME=CHECKPOINT ...]" >&2; exit 2; fi
OUT=$1
shift
FRAMES=${FRAMES:-200} SEED=${SEED:-4049} TURN=${TURN:-45} THREADS=${THREADS:-2}
VOXELD=${VOXELD:-build/release/server/voxeld}
mkdir -p "$OUT"
STRAIGHT=$OUT/synthkitti_f${FRAMES}_s${SEED}
TURNED=$OUT/synthkitti_f${FRAMES}_s${SEED}_turn$TURN
[ -f "$STRAIGHT/ImageSets/val.txt" ] ||
  "$VOXELD" simulate --out "$STRAIGHT" --frames "$FRAMES" --seed "$SEED" --no-images > "$OUT/simulate.log" 2>&1
[ -f "$TURNED/ImageSets/val.txt" ] ||
  "$VOXELD" simulate --out "$TURNED" --frames "$FRAMES" --seed "$SEED" --no-images --road-turn "$TURN" \
    >> "$OUT/simulate.log" 2>&1

# "3D BEV IoU" of one checkpoint on one tree: the strict (official) table's Car moderate AP40 rows.
score() {
  local ckpt=$1 data=$2 dir=$3
  "$VOXELD" detect --model "$ckpt" --data "$data" --frames all --out "$dir/results" --threads "$THREADS" > "$dir.log" 2>&1
  "$VOXELD" eval --gt "$data/training/label_2" --det "$dir/results" --classes Car >> "$dir.log" 2>&1
  awk '/IoU set .strict/ { s = 1 } /IoU set .lenient/ { s = 0 }
       s && $1 == "Car" && $2 == "3d" { d = $6 } s && $1 == "Car" && $2 == "bev" { b = $6 }
       /per-frame 3D IoU/ { for (i = 1; i <= NF; i++) if ($i == "mean") m = $(i + 1) }
       END { print d, b, m }' "$dir.log"
}

printf '%-24s %26s | %26s | %s\n' "" "roads ahead: 3D / BEV, IoU" "turned +/-$TURN: 3D / BEV, IoU" "turned - ahead (3D)"
for spec in "$@"; do
  name=${spec%%=*} ckpt=${spec#*=}
  [ -f "$ckpt" ] || { echo "turned_roads: $name: no checkpoint $ckpt" >&2; exit 1; }
  mkdir -p "$OUT/$name"
  read -r s3 sb si <<< "$(score "$ckpt" "$STRAIGHT" "$OUT/$name/straight")"
  read -r t3 tb ti <<< "$(score "$ckpt" "$TURNED" "$OUT/$name/turned")"
  printf '%-24s %8.2f / %6.2f, %6s | %8.2f / %6.2f, %6s | %+6.2f\n' "$name" "$s3" "$sb" "$si" "$t3" "$tb" "$ti" \
    "$(awk -v a="$t3" -v b="$s3" 'BEGIN { print a - b }')" | tee -a "$OUT/scores.txt"
done
