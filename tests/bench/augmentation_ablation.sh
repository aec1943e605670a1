#!/usr/bin/env bash
# Table I's augmentation step, (d) -> (e), taken apart (issue 27): row (d)'s network (stacked VFE, sparse middle
# layers, cpu_default's grid) trained at equal samples with no augmentation, the seed's whole augmentation, and each
# of its parts alone, on few enough frames that the unaugmented network overfits (the regime augmentation is for).
# Every run: the first FRAMES frames of SynthKITTI seed 2027's train split (360 frames, 20% val), EPOCHS epochs under
# the one-cycle schedule, no flip and no ground-truth sampling, validated on the 72 val frames every VAL_EVERY epochs
# (a multiple of it ends the run); the figures are the last validation's.
#   [FRAMES=48] [EPOCHS=30] [VAL_EVERY=5] [SEEDS=1,2] [VARIANTS=none,object,...] tests/bench/augmentation_ablation.sh OUT
# Variants: none, seed (all four parts), object (per-object rotation U[-pi/10, pi/10] and translation N(0, 1) m),
# global (rotation U[-pi/4, pi/4] and scaling U[0.95, 1.05]), rotation, scale; "+4anchors" adds anchors at 45 and
# 135 degrees to the two of 0 and 90, "+nearest" matches anchors by the field's heading-blind nearest-BEV IoU
# (anchor_match = nearest_bev) instead of rotated IoU (e.g. rotation+nearest). Prints one line a run (Car moderate
# 3D / BEV AP40, mean frame IoU, train and val loss) and the mean and range of each variant over the seeds.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -lt 1 ]; then echo "usage: $0 OUT_DIR" >&2; exit 2; fi
OUT=$1
FRAMES=${FRAMES:-48} EPOCHS=${EPOCHS:-30} VAL_EVERY=${VAL_EVERY:-5} SEEDS=${SEEDS:-1,2}
VARIANTS=${VARIANTS:-none,seed,object,global,rotation,scale}
VOXELD=${VOXELD:-build/release/server/voxeld}
if [ $((EPOCHS % VAL_EVERY)) -ne 0 ]; then echo "augmentation_ablation: EPOCHS must be a multiple of VAL_EVERY" >&2; exit 2; fi
DATA=$OUT/synthkitti_f360_s2027
mkdir -p "$OUT"
[ -f "$DATA/ImageSets/val.txt" ] ||
  "$VOXELD" simulate --out "$DATA" --frames 360 --seed 2027 --no-images --val-fraction 0.2 > "$OUT/simulate.log" 2>&1

NONE=(--set aug_object_rotation=0 --set aug_object_translation=0 --set aug_global_rotation=0 --set 'aug_global_scale=1, 1')
OBJECT=(--set aug_object_rotation=0.314 --set aug_object_translation=1.0)
ROTATION=(--set aug_global_rotation=0.785)
SCALE=(--set 'aug_global_scale=0.95, 1.05')
FOUR=(--set 'anchor_rotations=0, 0.7853981633974483, 1.5707963267948966, 2.356194490192345')

summary=$OUT/runs.txt
: > "$summary"
IFS=, read -ra variants <<< "$VARIANTS"
IFS=, read -ra seeds <<< "$SEEDS"
for variant in "${variants[@]}"; do
  sets=("${NONE[@]}")  # later --set lines override earlier ones
  case ${variant%%+*} in
    none) ;;
    seed) sets+=("${OBJECT[@]}" "${ROTATION[@]}" "${SCALE[@]}") ;;
    object) sets+=("${OBJECT[@]}") ;;
    global) sets+=("${ROTATION[@]}" "${SCALE[@]}") ;;
    rotation) sets+=("${ROTATION[@]}") ;;
    scale) sets+=("${SCALE[@]}") ;;
    *) echo "augmentation_ablation: unknown variant '$variant'" >&2; exit 2 ;;
  esac
  mods=${variant#"${variant%%+*}"}
  while [ -n "$mods" ]; do
    mods=${mods#+}
    case ${mods%%+*} in
      4anchors) sets+=("${FOUR[@]}") ;;
      nearest) sets+=(--set anchor_match=nearest_bev) ;;
      *) echo "augmentation_ablation: unknown modifier '+${mods%%+*}' in '$variant'" >&2; exit 2 ;;
    esac
    mods=${mods#"${mods%%+*}"}
  done
  for seed in "${seeds[@]}"; do
    run=$OUT/${variant}_s$seed
    start=$(date +%s)
    "$VOXELD" train --config cpu_default --set middle=sparse --set vfe=stacked --set aug_flip=false \
      --set aug_gt_sampling=0 --set aug_bank_objects=0 "${sets[@]}" --data "$DATA:train" --val "$DATA:val" \
      --max-frames "$FRAMES" --epochs "$EPOCHS" --val-every "$VAL_EVERY" --seed "$seed" --threads 2 --out "$run" \
      > "$run.log" 2>&1 || { echo "augmentation_ablation: $variant seed $seed failed, see $run.log" >&2; exit 1; }
    last=$(tr '\r' '\n' < "$run.log" | grep -E "^epoch $EPOCHS: .*val loss" | tail -1)
    # "epoch E: train loss T, val loss V, Car moderate AP40 3d A / bev B, AP11 3d C, mean frame IoU M (S s)"
    read -r train val ap3d bev iou <<< "$(sed -E 's/.*train loss ([0-9.]+), val loss ([0-9.]+), Car moderate AP40 3d ([0-9.]+) \/ bev ([0-9.]+),.*mean frame IoU ([0-9.]+).*/\1 \2 \3 \4 \5/' <<< "$last")"
    printf '%-18s seed %s  3D AP40 %6.2f  BEV AP40 %6.2f  mean IoU %s  train loss %s  val loss %s  (%ds)\n' \
      "$variant" "$seed" "$ap3d" "$bev" "$iou" "$train" "$val" $(($(date +%s) - start)) | tee -a "$summary"
  done
done
echo "mean (range) over seeds $SEEDS, $FRAMES frames x $EPOCHS epochs = $((FRAMES * EPOCHS)) samples a run:"
awk '{ v=$1; a=$6; b=$9; n[v]++; s[v]+=a; t[v]+=b
       if (!(v in lo) || a < lo[v]) lo[v]=a; if (!(v in hi) || a > hi[v]) hi[v]=a
       if (!(v in order)) { order[v]=++k; name[k]=v } }
     END { for (i=1; i<=k; i++) { v=name[i]
             printf "  %-18s 3D AP40 %6.2f (%.2f-%.2f)  BEV AP40 %6.2f\n", v, s[v]/n[v], lo[v], hi[v], t[v]/n[v] } }' \
  "$summary"
