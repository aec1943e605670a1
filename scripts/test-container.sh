#!/usr/bin/env bash
# Builds docker/Dockerfile with podman and checks the image as a deployment uses it, with no Docker engine and no
# registry: the bookworm base comes from debootstrap (tagged docker.io/library/debian:bookworm, so that
# `FROM debian:bookworm` resolves locally); the server runs from the image with buildah's chroot isolation on a
# loopback port. Checks /health, /ready, a .bin upload (the same detections as the host binary), a train job;
# then a new container on the same state volume finds the job's record. Prints both image sizes (runtime stage and
# the one-stage build image) and the time taken. Removes every container and image it made
# (VOXELD_KEEP_BASE=1 keeps the debootstrapped base for the next run). Needs root (debootstrap, podman storage).
set -euo pipefail
cd "$(dirname "$0")/.."
SOURCE=$PWD
START=$(date +%s)
bash scripts/install-deps.sh --with-container-tools

BASE=docker.io/library/debian:bookworm
TAG=localhost/voxeld-test:$$
BUILD_TAG=localhost/voxeld-test-build:$$
PORT=${VOXELD_TEST_PORT:-18631}
KEY=container-test-key
WORK=$(mktemp -d /var/tmp/voxeld-container-XXXXXX)
MADE_BASE=0 CONTAINERS=() SERVER=""
HOST_VOXELD=${VOXELD_BINARY:-build/release/server/voxeld}

cleanup() {
  set +e
  if [ -n "$SERVER" ]; then stop_server; fi
  for c in "${CONTAINERS[@]}"; do buildah rm "$c" > /dev/null 2>&1; done
  podman rmi -f "$TAG" "$BUILD_TAG" > /dev/null 2>&1
  # The build's intermediate layers (untagged images that were not there before it ran).
  for id in $(podman images -a -q --filter dangling=true 2> /dev/null); do
    grep -qx "$id" "$WORK/images-before" 2> /dev/null || podman rmi -f "$id" > /dev/null 2>&1
  done
  if [ "$MADE_BASE" = 1 ] && [ "${VOXELD_KEEP_BASE:-0}" != 1 ]; then podman rmi -f "$BASE" > /dev/null 2>&1; fi
  rm -rf "$WORK"
}
trap cleanup EXIT

fail() {
  echo "test-container: FAIL: $*" >&2
  for log in "$WORK"/server-*.log; do [ -f "$log" ] && { echo "--- $log" >&2; tail -20 "$log" >&2; }; done
  exit 1
}
step() { echo "== test-container: $* ($(($(date +%s) - START)) s)"; }

# The state volume: a host directory the image's unprivileged user (uid 10001) owns.
STATE=$WORK/state
mkdir -p "$STATE" && chown 10001:10001 "$STATE"
DATA=$WORK/data
"$HOST_VOXELD" simulate --out "$DATA" --frames 2 --seed 4 > /dev/null
SCAN=../shared/kitti/training/velodyne/000008.bin
if [ ! -f "$SCAN" ]; then
  echo "note: $SCAN absent (see ../shared); checking a SynthKITTI frame instead"
  SCAN=$DATA/training/velodyne/000001.bin
fi

if ! podman image exists "$BASE"; then
  step "debootstrap bookworm (minbase) as $BASE"
  debootstrap --variant=minbase bookworm "$WORK/rootfs" http://deb.debian.org/debian > "$WORK/debootstrap.log" 2>&1 ||
    { tail -20 "$WORK/debootstrap.log"; fail "debootstrap failed"; }
  tar -C "$WORK/rootfs" -c . | podman import - "$BASE" > /dev/null
  rm -rf "$WORK/rootfs"
  MADE_BASE=1
fi

# The build context: the checkout's files that git tracks or would track (no build/, no node_modules).
step "build context"
mkdir -p "$WORK/context"
git ls-files -co --exclude-standard -z | tar --null -T - -c | tar -C "$WORK/context" -x
CCACHE=${CCACHE_DIR:-$HOME/.cache/ccache}
mkdir -p "$CCACHE"

podman images -a -q > "$WORK/images-before"
step "podman build (runtime stage)"
podman build --isolation chroot --format docker --pull=never -v "$CCACHE:/ccache" -f docker/Dockerfile \
  -t "$TAG" "$WORK/context" > "$WORK/build.log" 2>&1 || { tail -40 "$WORK/build.log"; fail "podman build failed"; }
podman build --isolation chroot --format docker --pull=never -v "$CCACHE:/ccache" -f docker/Dockerfile \
  --target build -t "$BUILD_TAG" "$WORK/context" > "$WORK/build-stage.log" 2>&1 ||
  { tail -20 "$WORK/build-stage.log"; fail "podman build --target build failed"; }
RUNTIME_BYTES=$(podman image inspect --format '{{.Size}}' "$TAG")
BUILD_BYTES=$(podman image inspect --format '{{.Size}}' "$BUILD_TAG")
echo "image sizes: runtime $((RUNTIME_BYTES / 1000000)) MB, one-stage (build stage) $((BUILD_BYTES / 1000000)) MB"
[ "$RUNTIME_BYTES" -lt "$BUILD_BYTES" ] || fail "the runtime image is not smaller than the build image"
[ "$(podman image inspect --format '{{.Config.User}}' "$TAG")" = voxeld ] || fail "the image does not run as voxeld"
podman image inspect --format '{{json .Config.Healthcheck}}' "$TAG" | grep -q health || fail "no HEALTHCHECK"
podman image inspect --format '{{json .Config.Volumes}}' "$TAG" | grep -q /var/lib/voxeld || fail "no state volume"

# One server from the image, on the host's loopback (chroot isolation shares the host's network).
start_server() {
  local ctr
  ctr=$(buildah from --pull-never "$TAG")
  CONTAINERS+=("$ctr")
  # buildah mounts the image's own VOLUME (an empty anonymous one) over a -v at the same path about one run in
  # three (measured: 7 of 10); the working container drops that declaration so the state volume is the one mounted.
  buildah config --volume /var/lib/voxeld- "$ctr"
  buildah run --isolation chroot -v "$STATE:/var/lib/voxeld" -v "$(realpath "$DATA"):/data/synth:ro" "$ctr" -- \
    env VOXELD_API_KEY=$KEY voxeld serve --host 127.0.0.1 --port "$PORT" --state-dir /var/lib/voxeld \
    --model-dir /opt/voxeld/model/zoo --data-root /data/synth > "$WORK/server-${#CONTAINERS[@]}.log" 2>&1 &
  SERVER=$!
  for _ in $(seq 1 240); do
    curl -fs "localhost:$PORT/ready" > /dev/null 2>&1 && return 0
    kill -0 "$SERVER" 2> /dev/null || { cat "$WORK/server-${#CONTAINERS[@]}.log"; fail "the server exited"; }
    sleep 0.5
  done
  cat "$WORK/server-${#CONTAINERS[@]}.log"
  fail "the server in the container never became ready"
}
stop_server() {
  [ -n "$SERVER" ] || return 0
  # SIGTERM to the server itself (buildah's chroot runner does not forward it), then wait for the runner.
  pkill -TERM -f "voxeld serve --host 127.0.0.1 --port $PORT " 2> /dev/null || true
  wait "$SERVER" 2> /dev/null || true
  SERVER=""
}
api() { curl -fsS -H "Authorization: Bearer $KEY" "$@"; }

step "server from the image"
start_server
curl -fs "localhost:$PORT/health" | grep -q '"ok"' || fail "/health"
curl -fs "localhost:$PORT/ready" | grep -q '"ready"' || fail "/ready"
curl -fs --data-binary "@$SCAN" -H 'Content-Type: application/octet-stream' "localhost:$PORT/v1/detect" \
  > "$WORK/container.json" || fail "detection upload"
"$HOST_VOXELD" detect --model model/zoo/cpu_real_roi_pair.ckpt "$SCAN" --json 2> /dev/null > "$WORK/host.json"
python3 - "$WORK/container.json" "$WORK/host.json" << 'EOF' || fail "the image's detections differ from the host's"
import json, sys
a, b = (json.load(open(p))["detections"] for p in sys.argv[1:3])
assert len(a) == len(b) and len(a) > 0, f"{len(a)} detections in the container, {len(b)} on the host"
for x, y in zip(a, b):
    assert x["label"] == y["label"] and abs(x["score"] - y["score"]) <= 1e-4, (x, y)
    assert all(abs(u - v) <= 1e-4 for u, v in zip(x["box"], y["box"])), (x, y)
print(f"detections: {len(a)} boxes, the same as the host binary's (scores and boxes within 1e-4)")
EOF

step "train job"
JOB=$(api -H 'Content-Type: application/json' \
  -d '{"kind": "train", "data": [{"root": "/data/synth", "split": "trainval"}], "epochs": 1}' \
  "localhost:$PORT/v1/jobs" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
for _ in $(seq 1 600); do
  STATE_NOW=$(api "localhost:$PORT/v1/jobs/$JOB" | python3 -c 'import json,sys; print(json.load(sys.stdin)["state"])')
  case "$STATE_NOW" in succeeded) break ;; failed | cancelled | interrupted) fail "train job $JOB $STATE_NOW" ;; esac
  sleep 1
done
[ "$STATE_NOW" = succeeded ] || fail "train job $JOB still $STATE_NOW"
echo "train job $JOB succeeded"
stop_server

step "a new container on the same state volume"
start_server
api "localhost:$PORT/v1/jobs/$JOB" > "$WORK/job.json" ||
  fail "the new container lost job $JOB: $(api "localhost:$PORT/v1/jobs" 2>&1 | head -c 600; ls -la "$STATE" "$STATE/jobs")"
python3 - "$WORK/job.json" << 'EOF' || fail "the new container lost the job's record"
import json, sys
j = json.load(open(sys.argv[1]))
assert j["state"] == "succeeded" and j["checkpoint"], j
print("job %d found by the new container: %s, checkpoint %s" % (j["id"], j["state"], j["checkpoint"]))
EOF
api "localhost:$PORT/v1/jobs/$JOB/artifacts" | grep -q 'train/latest.ckpt' || fail "the job's artifacts are gone"
stop_server
echo "test-container: passed in $(($(date +%s) - START)) s"
