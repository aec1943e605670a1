#!/usr/bin/env bash
# The figures a real-scan model's card gives (issue 26): Car AP40 on real-val (tests/bench/real_val.sh), on drive
# 0005 (../shared/kitti_drive0005: held out, or same-drive once trained on) and on SynthKITTI val (seed 2026's
# 300-frame val split of 1500 frames, written into OUT once), real-val and drive 0005 scored as one set (98 moderate
# cars, the steadier real figure, with its bootstrap interval and its cars' box precision by range), and the false
# cars a frame on both real sets.
#   [THREADS=2] tests/bench/real_scan_card.sh MODEL OUT_DIR [voxeld detect flags, e.g. --test-time-flip]
# A false car is a detection scoring >= 0.5 whose centre lies more than 2 m (bird's eye view) from every labelled
# object of any type and whose 2D box centre lies in no DontCare region: `voxeld mine-negatives --score 0.5
# --clearance 2`, counted. Prints one line a set: 3D and BEV AP40 at easy / moderate / hard (strict IoU), then the
# ground truth's own AP40 where the devkit's sampling caps it (40 objects or fewer), then the false cars.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -lt 2 ]; then echo "usage: $0 MODEL OUT_DIR [detect flags]" >&2; exit 2; fi
MODEL=$1 OUT=$2
shift 2
THREADS=${THREADS:-2}
VOXELD=${VOXELD:-build/release/server/voxeld}
D5=../shared/kitti_drive0005
for d in ../shared/kitti ../shared/kitti_extra "$D5"; do
  if [ ! -d "$d/training" ]; then echo "real_scan_card: $d is absent; nothing to measure" >&2; exit 0; fi
done
mkdir -p "$OUT"
tests/bench/real_val.sh "$MODEL" "$OUT/realval" --threads "$THREADS" "$@" > "$OUT/realval.log"

SYNTH=$OUT/synthkitti_f1500_s2026
[ -f "$SYNTH/ImageSets/val.txt" ] ||
  "$VOXELD" simulate --out "$SYNTH" --frames 1500 --seed 2026 --no-images > "$OUT/simulate.log" 2>&1
# detect_and_score NAME ROOT FRAMES: results in OUT/NAME, the eval JSON in OUT/NAME.json.
detect_and_score() {
  "$VOXELD" detect --model "$MODEL" --data "$2" --frames "$3" --out "$OUT/$1" --threads "$THREADS" "${@:4}" \
    > "$OUT/$1.detect.log" 2>&1
  "$VOXELD" eval --gt "$2/training/label_2" --det "$OUT/$1" --frames "$3" --classes Car --json "$OUT/$1.json" \
    > "$OUT/$1.txt"
}
detect_and_score drive0005 "$D5" "$D5/ImageSets/all.txt" "$@"
detect_and_score synthkitti_val "$SYNTH" "$SYNTH/ImageSets/val.txt" "$@"
# Real-val and drive 0005 as one set (34 + 64 moderate cars): the trees' frame ids collide, so a --det each.
"$VOXELD" eval --gt "$OUT/realval/tree/training/label_2" --gt "$D5/training/label_2" --det "$OUT/realval/results" \
  --det "$OUT/drive0005" --frames "$OUT/realval/tree/ImageSets/realval.txt" --frames "$D5/ImageSets/all.txt" \
  --classes Car --bootstrap 1000 --json "$OUT/real_pooled.json" > "$OUT/real_pooled.txt"

# false_cars ROOT:SPLIT NAME: the count of mined negatives at score 0.5 (the detect flags do not apply here).
false_cars() {
  "$VOXELD" mine-negatives --model "$MODEL" --data "$1" --score 0.5 --clearance 2 --out "$OUT/$2" \
    --threads "$THREADS" > "$OUT/$2.log" 2>&1
  cat "$OUT/$2"/training/label_2/*.txt 2> /dev/null | grep -c . || true
}
FP_RV=$(false_cars "$OUT/realval/tree:realval" false_cars_realval)
FP_D5=$(false_cars "$D5:all" false_cars_drive0005)

N_RV=$(grep -c . "$OUT/realval/tree/ImageSets/realval.txt") N_D5=$(grep -c . "$D5/ImageSets/all.txt")
python3 - "$OUT" "$FP_RV" "$N_RV" "$FP_D5" "$N_D5" << 'PY'
import json, sys
out, fp_rv, n_rv, fp_d5, n_d5 = sys.argv[1], *map(int, sys.argv[2:])
sets = [("real-val", "realval/realval.json"), ("  same-drive", "realval/samedrive.json"),
        ("  other drives", "realval/otherdrives.json"), ("drive 0005", "drive0005.json"),
        ("real, pooled", "real_pooled.json"), ("SynthKITTI val", "synthkitti_val.json")]
for name, path in sets:
    r = json.load(open(f"{out}/{path}"))
    car = r["strict"]["Car"]
    ap = lambda m: " / ".join(f"{car[m][d]['AP40']:.2f}" for d in ("easy", "moderate", "hard"))
    ceiling = car["ceiling"]
    limit = ""
    if any(ceiling[d]["AP40"] < 100 for d in ceiling):
        limit = "  (ceiling " + " / ".join(f"{ceiling[d]['AP40']:.2f}" for d in ("easy", "moderate", "hard")) + ")"
    print(f"{name:16s} 3D AP40 E/M/H {ap('3d'):23s} BEV AP40 {ap('bev'):23s} frames {r['frames']}{limit}")
pooled = json.load(open(f"{out}/real_pooled.json"))
low, high = pooled["strict"]["Car"]["3d"]["moderate"]["AP40_interval"]
print(f"real, pooled     3D AP40 moderate, 90% bootstrap interval over frames (1000 resamples): [{low:.2f}, {high:.2f}]")
for b in pooled["per_frame_iou"]["by_range"]:
    if b["cars"]:
        print(f"real, pooled     moderate cars {b['range'][0]:.0f}-{b['range'][1]:.0f} m: {b['cars']}, 3D IoU >= 0.7 "
              f"{b['reach_3d_0.7']}, BEV >= 0.7 {b['reach_bev_0.7']}, length error {b['length_error']:+.2f} m "
              f"(|{b['abs_length_error']:.2f}|), along the ray {b['along_ray_error']:+.2f} m")
print(f"false cars a frame (score >= 0.5, the model alone: not with the detect flags): real-val {fp_rv / n_rv:.2f} ({fp_rv}), drive 0005 {fp_d5 / n_d5:.2f} ({fp_d5})")
PY
