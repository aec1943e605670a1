#!/usr/bin/env bash
# Tracking on real consecutive scans: the 62 scans of ../shared/kitti_drive0005 are every third scan of KITTI
# tracking training sequence 0000, and its tracking/label_02/0000.txt their track labels. This lays them out as a
# KITTI tracking tree (links, under OUT), runs `voxeld track` with the served default and the plain baseline (every
# detection its own track), and scores both with `voxeld eval-tracking` (the devkit's CLEAR MOT and TrackEval's
# HOTA). Usage: tests/bench/track_drive0005.sh [OUT] [MODEL]   (OUT default ../runs/track0005)
set -euo pipefail
cd "$(dirname "$0")/../.."
D5=${VOXELD_SHARED_DIR:-../shared}/kitti_drive0005
OUT=${1:-../runs/track0005}
MODEL=${2:-model/zoo/cpu_real_roi_pair.ckpt}
V=build/release/server/voxeld
if [ ! -f "$D5/tracking/label_02/0000.txt" ]; then
  echo "skipped: $D5/tracking/label_02/0000.txt not found"
  exit 0
fi
mkdir -p "$OUT/training/velodyne/0000" "$OUT/training/calib" "$OUT/label_02"
D5_ABS=$(cd "$D5" && pwd)
for scan in "$D5_ABS"/training/velodyne/*.bin; do ln -sf "$scan" "$OUT/training/velodyne/0000/"; done
ln -sf "$D5_ABS/training/calib/$(ls "$D5_ABS/training/calib" | head -1)" "$OUT/training/calib/0000.txt"
ln -sf "$D5_ABS/tracking/label_02/0000.txt" "$OUT/label_02/0000.txt"
# The default tracker; with ego-motion from ICP; with one threshold (min-score = birth-score); the baseline.
for run in tracker icp one_threshold baseline; do
  extra=()
  [ "$run" = icp ] && extra=(--ego-motion icp)
  [ "$run" = one_threshold ] && extra=(--min-score 0.7)
  [ "$run" = baseline ] && extra=(--association none)
  $V track --model "$MODEL" --data "$OUT" --sequences 0000 --out "$OUT/$run" "${extra[@]}" 2> /dev/null
  $V eval-tracking --gt "$OUT/label_02" --det "$OUT/$run" --classes Car --protocol both --json "$OUT/$run.json" \
    > "$OUT/$run.txt"
done
printf '%-14s %8s %8s %6s %6s %6s %6s\n' run MOTA HOTA IDS FP FN IDSW_te
for run in tracker icp one_threshold baseline; do
  mota=$(awk '$1 == "car" && NF == 14 { print $2, $10, $13, $14; exit }' "$OUT/$run.txt")
  hota=$(awk '$1 == "car" && NF == 12 { print $2, $8; exit }' "$OUT/$run.txt")
  read -r m ids fp fn <<< "$mota"
  read -r h idsw <<< "$hota"
  printf '%-14s %8s %8s %6s %6s %6s %6s\n' "$run" "$m" "$h" "$ids" "$fp" "$fn" "$idsw"
done
