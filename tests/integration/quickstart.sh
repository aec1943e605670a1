#!/usr/bin/env bash
# The README's first screen, as written: the serve command of its quick start (without the build, which this run
# already did, on a free port instead of 8080) and its detection block on a simulated frame, in a scratch
# directory. Needs nothing from ../shared. Fails unless the answer holds a car.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
extract() { sed -n "/<!-- $1:begin -->/,/<!-- $1:end -->/p" README.md | sed '1,2d;$d' | sed '$d'; }
start=$(extract quickstart)
detect=$(extract quickstart-detect)
[ -n "$start" ] && [ -n "$detect" ] || { echo "README.md lacks its quickstart blocks"; exit 1; }
grep -q '^scripts/build.sh && build/release/server/voxeld serve$' <<< "$start" || { echo "no build-and-serve command"; exit 1; }
grep -q '^scripts/test.sh$' <<< "$start" || { echo "no test command on the first screen"; exit 1; }
[ "$(grep -n 'scripts/test.sh' README.md | head -1 | cut -d: -f1)" -le 40 ] || { echo "the test command is past line 40"; exit 1; }
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
work=$(mktemp -d)
trap 'kill $(jobs -p) 2> /dev/null || true; rm -rf "$work"' EXIT
XDG_STATE_HOME="$work/state" build/release/server/voxeld serve --port "$port" > "$work/serve.log" 2>&1 &
for _ in $(seq 1 300); do
  curl -sf "localhost:$port/ready" > /dev/null 2>&1 && break
  sleep 0.2
done
detect=${detect//build\/release\/server\/voxeld/$root/build/release/server/voxeld}
detect=${detect//localhost:8080/localhost:$port}
out=$(cd "$work" && bash -euo pipefail -c "$detect")
python3 - "$out" << 'PY'
import json, sys
text = sys.argv[1]
answer = json.loads(text[text.index("\n{") + 1:] if not text.startswith("{") else text)  # after simulate's lines
cars = [d for d in answer["detections"] if d["label"] == "Car"]
assert cars, "no car in the quick start's answer: " + sys.argv[1][:400]
assert all(len(d["box"]) == 7 for d in cars)
print(f"quickstart: {len(cars)} cars, the first at score {cars[0]['score']:.3f}: the README's commands ran as written")
PY
