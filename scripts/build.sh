#!/usr/bin/env bash
# Installs what is missing, then configures and builds voxeld (Release) into build/release.
# Idempotent: a second run only rebuilds what changed.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/install-deps.sh ${VOXELD_TEST_TOOLS:+--with-test-tools}
BUILD_DIR=${VOXELD_BUILD_DIR:-build/release}
if [ ! -f "$BUILD_DIR/build.ninja" ]; then
  cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release "$@"
fi
cmake --build "$BUILD_DIR" -j "$(nproc)"
echo "build: $BUILD_DIR/server/voxeld"
