#!/usr/bin/env bash
# The real validation protocol of issue 12: a model's Car detections on 18 real KITTI frames of 14 drives
# (the 9 of ../shared/kitti/ImageSets/val.txt and the 9 of ../shared/kitti_extra/ImageSets/all.txt), scored by
# `voxeld eval` (both IoU sets, AP40 and AP11); then the same on the 4 frames of drive 2011_09_26_0052 (same-drive,
# to report apart when its unlabelled scans were trained on) and on the other 14.
#   [CLASSES=Car,Pedestrian,Cyclist] tests/bench/real_val.sh MODEL OUT_DIR [voxeld detect flags, e.g. --first-stage-only]
# Writes OUT_DIR/tree (links to the frames), OUT_DIR/results, OUT_DIR/{realval,samedrive,otherdrives}.{txt,json}
# and prints one summary line a set and class (CLASSES, default Car): 3D / BEV AP40 (and AP11) at easy / moderate /
# hard with the GT counts.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -lt 2 ]; then echo "usage: $0 MODEL OUT_DIR [detect flags]" >&2; exit 2; fi
MODEL=$1 OUT=$2; shift 2
CLASSES=${CLASSES:-Car}
KITTI=../shared/kitti EXTRA=../shared/kitti_extra
for d in "$KITTI" "$EXTRA"; do
  if [ ! -d "$d/training" ]; then echo "real_val: $d is absent; nothing to measure" >&2; exit 0; fi
done
VOXELD=${VOXELD:-build/release/server/voxeld}
rm -rf "$OUT/tree" "$OUT/results"
mkdir -p "$OUT/tree/training"/{velodyne,label_2,calib,image_2} "$OUT/tree/ImageSets" "$OUT/results"
: > "$OUT/tree/ImageSets/realval.txt"
for pair in "$KITTI:$KITTI/ImageSets/val.txt" "$EXTRA:$EXTRA/ImageSets/all.txt"; do
  root=${pair%%:*} list=${pair#*:}
  while read -r id; do
    [ -n "$id" ] || continue
    for sub in velodyne:bin label_2:txt calib:txt image_2:png; do
      f="$root/training/${sub%%:*}/$id.${sub#*:}"
      [ -f "$f" ] && ln -sf "$(realpath "$f")" "$OUT/tree/training/${sub%%:*}/"
    done
    echo "$id" >> "$OUT/tree/ImageSets/realval.txt"
  done < "$list"
done
printf '%s\n' 001206 001497 001966 004587 > "$OUT/tree/ImageSets/samedrive.txt"
grep -vxF -f "$OUT/tree/ImageSets/samedrive.txt" "$OUT/tree/ImageSets/realval.txt" > "$OUT/tree/ImageSets/otherdrives.txt"

"$VOXELD" detect --model "$MODEL" --data "$OUT/tree" --frames "$OUT/tree/ImageSets/realval.txt" --out "$OUT/results" "$@" \
  2> "$OUT/detect.log" > /dev/null
grep '^stages' "$OUT/detect.log" || true
for set in realval samedrive otherdrives; do
  "$VOXELD" eval --gt "$OUT/tree/training/label_2" --det "$OUT/results" --frames "$OUT/tree/ImageSets/$set.txt" \
    --classes "$CLASSES" --json "$OUT/$set.json" > "$OUT/$set.txt"
  # The strict set's 3D and BEV rows and the lenient set's: "AP40 E M H | AP11 E M H | GT E M H".
  awk -v set="$set" -v classes="$CLASSES" '
    /IoU set .strict/ { s = "strict" } /IoU set .lenient/ { s = "lenient" }
    BEGIN { n = split(classes, list, ","); for (i = 1; i <= n; ++i) wanted[list[i]] = 1 }
    ($1 in wanted) && ($2 == "3d" || $2 == "bev") && $5 != "not" {
      printf "%-12s %-7s %-10s %-3s IoU %s  AP40 %6s %6s %6s  AP11 %6s %6s %6s  GT %s %s %s\n", set, s, $1, $2, $3, $5, $6, $7, $9, $10, $11, $13, $14, $15 }
    /^per-frame/ { printf "%-12s mean best 3D IoU a moderate car %s over %s frames (%s %s\n", set, $14, $16, $18, $19 }' "$OUT/$set.txt"
done
