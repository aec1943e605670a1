#!/usr/bin/env bash
# `voxeld eval-tracking` against the official KITTI tracking devkit's script on the 8 sets of
# ../shared/kitti_tracking_vectors, each run as a user runs it (a process a set, both classes), the wall time of each
# averaged over repeats. The devkit is not part of voxeld: give the directory holding its evaluate_tracking.py (and
# mailpy.py; munkres from Debian's python3-munkres or beside it), e.g. CenterTrack's src/tools/eval_kitti_track.
# Usage: tests/bench/tracking_speed.sh DEVKIT_DIR [REPEATS]
set -euo pipefail
cd "$(dirname "$0")/../.."
DEVKIT=${1:-}
REPEATS=${2:-10}
VECTORS=${VOXELD_SHARED_DIR:-../shared}/kitti_tracking_vectors
V=$(pwd)/build/release/server/voxeld
PY=${PYTHON:-/usr/bin/python3}
if [ -z "$DEVKIT" ] || [ ! -f "$DEVKIT/evaluate_tracking.py" ]; then
  echo "skipped: give the devkit's directory (evaluate_tracking.py) as the first argument"
  exit 0
fi
if [ ! -f "$VECTORS/expected.json" ]; then echo "skipped: $VECTORS absent"; exit 0; fi
DEVKIT=$(cd "$DEVKIT" && pwd)
VECTORS=$(cd "$VECTORS" && pwd)
W=$(mktemp -d)
trap 'rm -rf "$W"' EXIT
mkdir -p "$W/tools/eval_kitti_track/data/tracking"
cp "$VECTORS/gt/evaluate_tracking.seqmap" "$W/tools/eval_kitti_track/data/tracking/"
cp -r "$VECTORS/gt/label_02" "$W/tools/eval_kitti_track/data/tracking/"
# Each command's own wall time: perf stat's mean over REPEATS runs (it forks and execs them itself, so a shell
# loop's cost of a few milliseconds a process is not counted for either tool); a timed loop without perf.
elapsed_ns() {  # DIR COMMAND... -> mean nanoseconds
  local dir=$1; shift
  if command -v perf > /dev/null; then
    (cd "$dir" && perf stat -r "$REPEATS" "$@" 2>&1 > /dev/null) |
      awk '/seconds time elapsed/ { printf "%d\n", $1 * 1e9 }'
  else
    local start=$(date +%s%N)
    for _ in $(seq "$REPEATS"); do (cd "$dir" && "$@" > /dev/null); done
    echo $(( ($(date +%s%N) - start) / REPEATS ))
  fi
}
total_devkit=0 total_voxeld=0
printf '%-14s %12s %12s %7s\n' set devkit_ms voxeld_ms ratio
for set in exact dropped jitter idswitch false relabel empty pointrcnn_iou; do
  mkdir -p "$W/res_$set"
  cp "$VECTORS/results/$set/data/"*.txt "$W/res_$set/"
  devkit=$(PYTHONPATH="$DEVKIT" elapsed_ns "$W" "$PY" -W ignore "$DEVKIT/evaluate_tracking.py" "$W/res_$set")
  voxeld=$(elapsed_ns "$W" "$V" eval-tracking --gt "$VECTORS/gt/label_02" --det "$VECTORS/results/$set/data")
  total_devkit=$((total_devkit + devkit)) total_voxeld=$((total_voxeld + voxeld))
  awk -v s="$set" -v d="$devkit" -v v="$voxeld" 'BEGIN { printf "%-14s %12.1f %12.2f %6.1fx\n", s, d / 1e6, v / 1e6, d / v }'
done
awk -v d="$total_devkit" -v v="$total_voxeld" 'BEGIN { printf "%-14s %12.1f %12.2f %6.1fx\n", "all 8", d / 1e6, v / 1e6, d / v }'
