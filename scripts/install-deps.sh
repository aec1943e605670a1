#!/usr/bin/env bash
# The one place voxeld's system packages are named. Idempotent: installs only what is missing.
# Used by README.md, .ci/run and docker/Dockerfile. Debian bookworm.
set -euo pipefail

PACKAGES=(
  # toolchain
  g++ cmake ninja-build ccache pkg-config git clang-format
  # networks: LibTorch C++ API (CPU build in Debian)
  libtorch-dev
  # HTTP server/client and JSON at the server edge
  libcpp-httplib-dev nlohmann-json3-dev libssl-dev libbrotli-dev zlib1g-dev
  # command-line parsing (subcommands of the one voxeld binary)
  libcli11-dev
  # geometry, point cloud file formats, images
  libeigen3-dev libpcl-dev libopencv-dev
  # job records; the contract as JSON for the docs page
  libsqlite3-dev sqlite3 libyaml-cpp-dev
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  # integration tests: curl for smoke checks
  curl ca-certificates
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "install-deps: done"
