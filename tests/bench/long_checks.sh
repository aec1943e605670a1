#!/usr/bin/env bash
# The long training checks (tests/bench/long_checks.cpp) on the Release build: about 9 minutes on 2 cores.
#   tests/bench/long_checks.sh [GTEST_FILTER]
set -euo pipefail
cd "$(dirname "$0")/../.."
cmake --build build/release --target voxeld_long_checks > /dev/null
build/release/tests/voxeld_long_checks --gtest_filter="${1:-*}"
