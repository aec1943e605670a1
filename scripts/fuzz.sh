#!/usr/bin/env bash
# The libFuzzer targets of tests/fuzz (clang 14, ASan + UBSan): builds build/fuzz, gathers each target's corpus
# (tests/fuzz/seeds, samples of the real files in ../shared where present, and what earlier runs found
# interesting, kept in build/fuzz/corpus), replays every input in tests/fuzz/regressions/TARGET, then fuzzes each
# target for SECONDS (default 20), as many targets at once as there are cores. A crash, leak, sanitizer report or an
# exception other than voxeld::Error fails the run; libFuzzer writes the input as build/fuzz/crash-* (copy it into
# tests/fuzz/regressions/TARGET once fixed).
#   scripts/fuzz.sh [SECONDS] [TARGET ...]
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_EACH=${1:-20}
shift || true
TARGETS=("$@")
SHARED=../shared

if [ ! -f build/fuzz/build.ninja ]; then
  CC=clang-14 CXX=clang++-14 cmake -S . -B build/fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOXELD_FUZZ=ON \
    -DVOXELD_BUILD_BENCH=OFF > /dev/null
fi
cmake --build build/fuzz -j "$(nproc)" --target voxeld_fuzzers
# Every target tests/fuzz/CMakeLists.txt builds, unless some are named.
if [ ${#TARGETS[@]} -eq 0 ]; then
  for bin in build/fuzz/tests/fuzz/fuzz_*; do TARGETS+=("${bin##*/fuzz_}"); done
fi

# Seeds from ../shared: a few of each kind of real file (a .bin cut to its first 4096 points).
seed_from_shared() {
  local target=$1 dir=build/fuzz/corpus/$1
  mkdir -p "$dir"
  cp tests/fuzz/seeds/"$target"/* "$dir"/ 2> /dev/null || true
  [ -d "$SHARED/kitti" ] || return 0
  case "$target" in
    labels) cp "$SHARED"/kitti/training/label_2/00000{0,1,2,3,8}.txt "$dir"/ 2> /dev/null || true ;;
    calib) cp "$SHARED"/kitti/training/calib/00000{0,8}.txt "$dir"/ 2> /dev/null || true ;;
    results) cp "$SHARED"/kitti_eval_vectors/perturb/00000{0,1,2}.txt "$dir"/ 2> /dev/null || true ;;
    kitti_bin) head -c 65536 "$SHARED"/kitti/training/velodyne/000000.bin > "$dir"/real_000000_head.bin || true ;;
  esac
  return 0
}
[ -d "$SHARED/kitti" ] || echo "fuzz: no $SHARED/kitti: seeds from tests/fuzz/seeds only"

export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
# One target: its regressions replayed, then fuzzed; what it printed goes to build/fuzz/TARGET.summary.
fuzz_one() {
  local t=$1 bin=build/fuzz/tests/fuzz/fuzz_$1
  seed_from_shared "$t"
  if [ -d tests/fuzz/regressions/"$t" ] && [ -n "$(ls -A tests/fuzz/regressions/"$t")" ]; then
    echo "== fuzz $t: replaying $(ls tests/fuzz/regressions/"$t" | wc -l) regression inputs"
    "$bin" -runs=0 tests/fuzz/regressions/"$t"/* > build/fuzz/"$t"-regressions.log 2>&1 ||
      { tail -40 build/fuzz/"$t"-regressions.log; return 1; }
  fi
  echo "== fuzz $t: ${SECONDS_EACH} s"
  # A fixed seed (VOXELD_FUZZ_SEED, default 1): from the same corpus, a run makes the same inputs in the same order.
  (cd build/fuzz && "../../$bin" -seed="${VOXELD_FUZZ_SEED:-1}" -max_total_time="$SECONDS_EACH" -max_len=65536 \
    -timeout=10 -rss_limit_mb=2048 \
    -print_final_stats=1 corpus/"$t" > "$t".log 2>&1) || { tail -60 build/fuzz/"$t".log; return 1; }
  grep -E "stat::number_of_executed_units|stat::new_units_added" build/fuzz/"$t".log | tr '\n' ' '
  echo "corpus $(ls build/fuzz/corpus/"$t" | wc -l) inputs"
}
export -f fuzz_one seed_from_shared
export SECONDS_EACH SHARED
# A target a core at once: each is one process, and 12 of them one after another were three minutes of the tests.
printf '%s\n' "${TARGETS[@]}" | xargs -P "$(nproc)" -I{} bash -c \
  'fuzz_one "$1" > build/fuzz/"$1".summary 2>&1; rc=$?; cat build/fuzz/"$1".summary; exit $rc' _ {}
