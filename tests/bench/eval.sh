#!/usr/bin/env bash
# Benchmark: score the expert and truncate:3 reference policies, first on
# valid_seen and valid_unseen, then on every split. Prints the scoring
# time (after reading the episodes), the whole run and peak RSS of each,
# and of writing the rollouts: the peaks do not grow with the rollouts.
#
#   tests/bench/eval.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
tmp=$(mktemp -d)
for splits in valid_seen,valid_unseen all; do
  sel=()
  [ "$splits" = all ] || sel=(--splits "$splits")
  for p in expert truncate:3; do
    /usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" rollouts -q --data "$data" "${sel[@]}" \
      --policy "$p" --out "$tmp/${p%%:*}.jsonl" 2>/dev/null
    read -r secs kb < "$tmp/time"
    echo "rollouts ($splits, $p): $(wc -l < "$tmp/${p%%:*}.jsonl") records in $secs s, peak RSS $((kb / 1024)) MB"
  done
  /usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" eval --data "$data" --layouts "$layouts" \
    --rollouts "$tmp/expert.jsonl" --rollouts "$tmp/truncate.jsonl" --name expert --name truncate3 --out "$tmp/out" 2> "$tmp/log"
  read -r secs kb < "$tmp/time"
  python3 - "$tmp/out/manifest.json" "$secs" "$kb" "$splits" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))["stages"]["eval"]
print(f"eval ({sys.argv[4]}): {m['counts']['read']} units read, {m['counts']['written']} scored; "
      f"scoring {m['scoring_seconds']:.3f} s, whole run {float(sys.argv[2]):.2f} s "
      f"(reading every episode for the expert cells), peak RSS {int(sys.argv[3]) / 1024:.0f} MB")
PY
  [ "$splits" = all ] || sed -n '7,10p' "$tmp/out/metrics.md"
  rm -rf "$tmp/out"
done
rm -rf "$tmp"
