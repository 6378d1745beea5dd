#!/usr/bin/env bash
# Benchmark: score every navigation subgoal of valid_seen and valid_unseen
# with the expert and truncate:3 reference policies. Prints the scoring
# time (after reading the episodes), the whole run and peak RSS.
#
#   tests/bench/eval.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
tmp=$(mktemp -d)
for p in expert truncate:3; do
  "$bin" rollouts --data "$data" --splits valid_seen,valid_unseen --policy "$p" --out "$tmp/${p%%:*}.jsonl" 2>/dev/null
done
/usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" eval --data "$data" --layouts "$layouts" \
  --rollouts "$tmp/expert.jsonl" --rollouts "$tmp/truncate.jsonl" --name expert --name truncate3 --out "$tmp/out" 2> "$tmp/log"
read -r secs kb < "$tmp/time"
python3 - "$tmp/out/manifest.json" "$secs" "$kb" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))["stages"]["eval"]
print(f"eval: {m['counts']['written']} units scored; scoring {m['scoring_seconds']:.3f} s, "
      f"whole run {float(sys.argv[2]):.2f} s (reading every episode for the expert cells), peak RSS {int(sys.argv[3]) / 1024:.0f} MB")
PY
sed -n '7,10p' "$tmp/out/metrics.md"
rm -rf "$tmp"
