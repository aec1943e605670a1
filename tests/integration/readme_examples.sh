#!/usr/bin/env bash
# Runs the server examples of docs/server.md (the block between the readme-examples markers) as written, from the
# repository root, on a free port instead of 8080 and with a private state directory. curl fails on any HTTP
# error status here, so every example must succeed. Exit 77 (skipped) without ../shared/kitti.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
if [ ! -d ../shared/kitti/training/velodyne ]; then
  echo "SKIP: ../shared/kitti is absent (the examples read its frames)"
  exit 77
fi
block=$(sed -n '/<!-- readme-examples:begin -->/,/<!-- readme-examples:end -->/p' docs/server.md | sed '1,2d;$d' | sed '$d')
[ -n "$block" ] || { echo "docs/server.md has no readme-examples block"; exit 1; }
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
block=${block//localhost:8080/localhost:$port}
block=${block//--api-key \"\$VOXELD_API_KEY\" &/--api-key \"\$VOXELD_API_KEY\" --port $port \&}
work=$(mktemp -d)
trap 'kill $(jobs -p) 2> /dev/null || true; rm -rf "$work" det.png' EXIT
export XDG_STATE_HOME="$work/state"
# Every curl of the block fails on an HTTP error and prints what it got (those with -f already fail).
curl() {
  case " $* " in
    *" -f"*) command curl "$@" ;;
    *) command curl --fail-with-body "$@" ;;
  esac
}
export -f curl
echo "== running the README's examples on port $port"
bash -euo pipefail -c "$block" > "$work/out.txt" 2>&1 || { cat "$work/out.txt"; echo "server examples FAILED"; exit 1; }
out=$(cat "$work/out.txt")
check() { grep -q -- "$1" <<< "$out" || { echo "$out" | tail -40; echo "server examples: no '$1' in the output"; exit 1; }; }
check '"status": "ready"'
check '"detections"'
check '"camera_box"'
check 'event: end'
check '"state": "succeeded"'
check '"loss_history"'
check '"AP40"'
check 'voxeld_jobs{state="succeeded"} 2'
[ "$(head -c 4 det.png | tail -c 3)" = "PNG" ] || { echo "det.png is not a PNG"; exit 1; }
echo "server examples: all $(grep -c '^curl\|^JOB\|^EVAL' <<< "$block") commands succeeded"
