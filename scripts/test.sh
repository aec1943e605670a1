#!/usr/bin/env bash
# Every test of voxeld: formatting, the Release build's unit and integration tests (ctest), and the unit tests
# again under AddressSanitizer + UndefinedBehaviorSanitizer, then the libFuzzer targets (scripts/fuzz.sh) for a short
# fixed time. Installs and builds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

VOXELD_TEST_TOOLS=1 bash scripts/build.sh
# Two tests at once on the cores: OpenMP's idle threads sleep soon instead of spinning on the other's cores (as the
# voxeld front sets it for its own processes; see server/front.cpp).
export GOMP_SPINCOUNT=${GOMP_SPINCOUNT:-3000}

echo "== clang-format check"
files=$(git ls-files '*.cpp' '*.h' 2>/dev/null || find model server client tests -name '*.cpp' -o -name '*.h')
clang-format --dry-run -Werror $files
echo "clang-format: $(echo "$files" | wc -w) files clean"

echo "== Release: unit and integration tests"
start=$(date +%s)
ctest --test-dir build/release --output-on-failure -j "$(nproc)" 2>&1 | tee build/release/ctest.log
[ "${PIPESTATUS[0]}" -eq 0 ] || exit 1
release_seconds=$(($(date +%s) - start))

echo "== AddressSanitizer + UBSan: unit tests"
if [ ! -f build/asan/build.ninja ]; then
  cmake -S . -B build/asan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOXELD_SANITIZE=ON -DVOXELD_BUILD_BENCH=OFF
fi
cmake --build build/asan -j "$(nproc)" --target voxeld_unit_tests
# Leaks inside third-party libraries' static initialisers are not ours to fix; everything else must be clean.
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
ctest --test-dir build/asan --output-on-failure -j "$(nproc)" -L unit

echo "== libFuzzer (clang 14, ASan + UBSan): every regression input, then 15 s a target"
bash scripts/fuzz.sh 15

echo "== The ten slowest tests (Release ctest, $release_seconds s in all)"
grep -E "Test +#[0-9]+: " build/release/ctest.log | sed -E 's/.*Test +#[0-9]+: ([^ ]+) .* ([0-9.]+) sec$/\2 \1/' |
  sort -rn | awk 'NR <= 10 {printf "%8.1f s  %s\n", $1, $2}'  # awk reads it all: no SIGPIPE under pipefail
