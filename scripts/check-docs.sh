#!/usr/bin/env bash
# The docs' rules: the README a front page (under 250 lines), no internal diary words (session or issue numbers)
# in the README, docs/ and the model cards, and every shell block of README.md and docs/ either run by a test (the
# marked regions: readme-examples, quickstart, quickstart-detect) or marked, on the line before it, with who runs
# it: <!-- run by PATH: ... --> naming a file that exists, or <!-- run by a person: ... -->.
set -euo pipefail
cd "$(dirname "$0")/.."
bad=0
lines=$(wc -l < README.md)
if [ "$lines" -ge 250 ]; then echo "README.md has $lines lines: keep it a front page (under 250), the manual in docs/"; bad=1; fi
words=$(grep -n -i -E '\b(sessions?|issues?) [0-9]+|Hardening, rounds? [0-9]+' README.md docs/*.md model/zoo/*.md \
  model/zoo/reports/*/*.md || true)
if [ -n "$words" ]; then
  echo "$words"
  echo "internal diary words above: date a figure (2026-12-20) or name a commit or a model file"
  bad=1
fi
blocks=0
for f in README.md docs/*.md; do
  while IFS=: read -r n why; do
    blocks=$((blocks + 1))
    case "$why" in
      tested) ;;
      "a person"*) ;;
      missing) echo "$f:$n: a shell block that no test runs and no '<!-- run by ... -->' line marks"; bad=1 ;;
      *) [ -e "${why%% *}" ] || { echo "$f:$n: marked as run by '${why%% *}', which does not exist"; bad=1; } ;;
    esac
  done < <(awk '
    /<!-- (readme-examples|quickstart|quickstart-detect):begin -->/ { inside = 1 }
    /<!-- (readme-examples|quickstart|quickstart-detect):end -->/ { inside = 0 }
    /^```sh/ {
      why = "missing"
      if (inside) why = "tested"
      else if (match(prev, /<!-- run by [^:]*/)) why = substr(prev, RSTART + 12, RLENGTH - 12)
      print NR ":" why
    }
    { prev = $0 }' "$f")
done
echo "docs: README.md $lines lines, $blocks shell blocks in README.md and docs/ checked"
exit "$bad"
