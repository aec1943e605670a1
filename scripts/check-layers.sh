#!/usr/bin/env bash
# The layers of model/ point down only: a file may include its own layer's headers and those of lower layers,
# never a higher one's nor a sibling's (docs/development.md lists them):
#   common -> io -> geometry -> kitti -> sim, render -> detector, eval -> net, track
set -euo pipefail
cd "$(dirname "$0")/../model"
declare -A rank=([common]=0 [io]=1 [geometry]=2 [kitti]=3 [sim]=4 [render]=4 [detector]=5 [eval]=5 [net]=6 [track]=6)
bad=0 checked=0
while IFS= read -r line; do
  file=${line%%:*}
  from=${file%%/*}
  to=$(sed -E 's/.*#include "([a-z_0-9]+)\/.*/\1/' <<< "$line")
  [ -n "${rank[$from]+x}" ] && [ -n "${rank[$to]+x}" ] || continue
  checked=$((checked + 1))
  if [ "$from" != "$to" ] && [ "${rank[$to]}" -ge "${rank[$from]}" ]; then
    echo "model/$file includes $to/ (layer ${rank[$to]}) from $from/ (layer ${rank[$from]}): layers point down only"
    bad=$((bad + 1))
  fi
done < <(grep -rn --include='*.h' --include='*.cpp' -E '^#include "[a-z_0-9]+/' . | sed 's|^\./||')
echo "layers: $checked includes between model/ directories checked, $bad pointing up"
[ "$bad" -eq 0 ]
