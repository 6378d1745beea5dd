#!/usr/bin/env bash
# Benchmark: closed-loop navigation over valid_seen and valid_unseen with
# the Python reference agent (schemas/reference_agent.py: eight views
# rendered and detected at every step) and with the follow-goal oracle (no
# views); prints units, successes, agent steps/s and peak RSS of each.
#
#   tests/bench/navigate.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
tmp=$(mktemp -d)
for who in "--policy follow-goal" "--agent python3 schemas/reference_agent.py"; do
  if [ "${who%% *}" = "--agent" ]; then
    set -- --agent "${who#--agent }"
  else
    set -- $who
  fi
  /usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" navigate -q --data "$data" --layouts "$layouts" \
    --splits valid_seen,valid_unseen "$@" --out "$tmp/nav.jsonl" 2> "$tmp/log"
  read -r secs kb < "$tmp/time"
  grep '^navigate' "$tmp/log"
  echo "  wall $secs s, peak RSS $((kb / 1024)) MB (alfred-prep; the agents are separate processes)"
done
rm -rf "$tmp"
