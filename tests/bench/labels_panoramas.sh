#!/usr/bin/env bash
# Benchmark: `labels --panoramas` memory against the number of episodes.
# Labels the valid splits only, train only, then every episode, against
# the same panorama table, and prints each run's time and peak RSS: the
# merge walk holds one episode's views at a time, so the peak follows the
# largest episode of the selection (train's are the largest), not the
# number of episodes.
#
#   tests/bench/labels_panoramas.sh DATA_ROOT LAYOUTS [PANORAMAS_DIR]
#
# PANORAMAS_DIR is the OUT/panoramas folder of a `panoramas` run over the
# whole release; without it one is rendered first (2.3 M views: about ten
# minutes on two cores).
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
tmp=$(mktemp -d)
pan=${3:-}
if [ -z "$pan" ]; then
  "$bin" panoramas -q --data "$data" --layouts "$layouts" --out "$tmp/pan"
  pan="$tmp/pan/panoramas"
fi
measure() {  # name, labels arguments...
  local name=$1; shift
  /usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" labels -q --data "$data" --panoramas "$pan" --out "$tmp/$name" "$@" > /dev/null
  read -r secs kb < "$tmp/time"
  awk -v n="$name" -v s="$secs" -v kb="$kb" 'BEGIN { printf "labels --panoramas, %-12s %7.2f s  peak RSS %5.0f MB\n", n, s, kb / 1024 }'
}
measure valid-splits --splits valid_seen,valid_unseen
measure train-only --splits train
measure every-split
rm -rf "$tmp"
