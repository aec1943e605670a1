#!/usr/bin/env bash
# The one place voxeld's system packages are named. Idempotent: installs only what is missing.
# Used by README.md, .ci/run and docker/Dockerfile. Debian bookworm.
set -euo pipefail
# --with-test-tools adds what only the tests need: Debian's chromium (the docs page in a real browser), clang 14
# and libFuzzer (tests/fuzz), Node.js
# if absent, and the npm packages of tests/contract (OpenAPI validator, JSON schema checks, playwright-core).
# --runtime installs only the shared libraries the two binaries load (the container's runtime stage).
# --with-container-tools adds podman, buildah and debootstrap (scripts/test-container.sh).
WITH_TEST_TOOLS=0 RUNTIME_ONLY=0 WITH_CONTAINER_TOOLS=0
case "${1:-}" in
  --with-test-tools) WITH_TEST_TOOLS=1 ;;
  --runtime) RUNTIME_ONLY=1 ;;
  --with-container-tools) WITH_CONTAINER_TOOLS=1 ;;
  "") ;;
  *) echo "install-deps: unknown option '$1' (--with-test-tools, --with-container-tools, --runtime)" >&2; exit 2 ;;
esac

# What `readelf -d` lists as NEEDED by build/release/server/voxeld-core (voxeld, the front, needs a subset) and
# client/voxeld-client, by Debian package.
RUNTIME_PACKAGES=(
  libtorch1.13 libopenblas0-openmp libgomp1
  libcpp-httplib0.11 libsqlite3-0 libpq5 libyaml-cpp0.7
  libpcl-common1.13 libpcl-io1.13 libpcl-sample-consensus1.13 libpcl-registration1.13 libpcl-filters1.13
  libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406
  ca-certificates
)

PACKAGES=(
  # toolchain
  g++ cmake ninja-build ccache pkg-config git clang-format
  # networks: LibTorch C++ API (CPU build in Debian), and OpenBLAS (OpenMP build, as LibTorch threads) as the
  # system BLAS: without it LibTorch's GEMMs run on the reference BLAS, 5-10x slower
  libtorch-dev libopenblas0-openmp
  # data-parallel training: the Gloo headers LibTorch's c10d ProcessGroupGloo.hpp includes (libtorch1.13 already
  # links the library, libgloo0)
  libgloo-dev
  # HTTP server/client and JSON at the server edge; zlib also checks checkpoints' CRC-32 before they are loaded
  libcpp-httplib-dev nlohmann-json3-dev libssl-dev libbrotli-dev zlib1g-dev
  # command-line parsing (subcommands of the one voxeld binary)
  libcli11-dev
  # geometry, point cloud file formats, images
  libeigen3-dev libpcl-dev libopencv-dev
  # job records: SQLite embedded, or a PostgreSQL server shared by replicas (libpq, PostgreSQL's own client);
  # the contract as JSON for the docs page
  libsqlite3-dev sqlite3 libpq-dev libyaml-cpp-dev
  # the web viewer's 3D drawing (three.js and its OrbitControls, embedded into the binary at build time)
  libjs-three
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  # integration tests: curl for smoke checks (and the README's examples)
  curl ca-certificates
)
if [ "$RUNTIME_ONLY" = 1 ]; then PACKAGES=("${RUNTIME_PACKAGES[@]}"); fi
if [ "$WITH_CONTAINER_TOOLS" = 1 ]; then PACKAGES=(podman buildah debootstrap crun uidmap git curl ccache); fi
if [ "$WITH_TEST_TOOLS" = 1 ]; then
  # clang 14 with libFuzzer (libclang-rt-14-dev) and its OpenMP runtime: the fuzz targets (scripts/fuzz.sh)
  # PostgreSQL's server (initdb, postgres): the cluster tests start one of their own
  PACKAGES+=(chromium clang-14 libclang-rt-14-dev libomp-14-dev postgresql)
  if ! command -v node > /dev/null; then PACKAGES+=(nodejs npm); fi
fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
else
  echo "install-deps: installing ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
  echo "install-deps: done"
fi

if [ "$WITH_TEST_TOOLS" = 1 ]; then
  contract="$(dirname "$0")/../tests/contract"
  # npm ci installs exactly package-lock.json; skipped when node_modules already matches it.
  if [ ! -f "$contract/node_modules/.package-lock.json" ] ||
     [ "$contract/package-lock.json" -nt "$contract/node_modules/.package-lock.json" ]; then
    (cd "$contract" && npm ci --no-audit --no-fund)
  fi
  echo "install-deps: test tools present (chromium, node $(node --version), tests/contract/node_modules)"
fi
