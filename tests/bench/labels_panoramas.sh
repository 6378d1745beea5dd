#!/usr/bin/env bash
# Benchmark: `labels --panoramas` memory against the number of episodes
# and against their size. Labels the valid splits only, train only, every
# episode, then two sets of 300 train episodes (the 300 with the most
# navigation actions, and 300 drawn at random with a fixed seed, each as a
# folder of links), against the same panorama table, and prints each
# run's time and peak RSS: the merge walk holds one episode's views at a
# time, so the peak follows the largest episodes of the selection (train's
# are the largest), not the number of episodes.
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
# A folder of links to 300 train episodes: those with the most navigation
# actions (the episodes with the most tokens), or a fixed random draw (the
# same 300 every run).
train=$(cd "$data/train" && pwd)
subset() {  # folder; reads "COUNT DIR" lines
  while read -r _ dir; do
    mkdir -p "$1/train/$(basename "$(dirname "$dir")")"
    ln -s "$dir" "$1/train/$(basename "$(dirname "$dir")")/"
  done
}
# "NAVIGATION_ACTIONS DIR" per train episode, in path order, read once.
grep -rcE --include=traj_data.json '"action": "(MoveAhead|Rotate[A-Za-z]*|Look[A-Za-z]*)"' "$train" |
  sed 's|^\(.*\)/traj_data.json:\([0-9]*\)$|\2 \1|' | sort -k2 > "$tmp/navigation"
sort -rn -k1,1 "$tmp/navigation" | sed -n 1,300p | subset "$tmp/largest"
# Through a pipe, as before: from a named file shuf draws another 300.
cat "$tmp/navigation" | shuf -n 300 --random-source=<(yes 300) | subset "$tmp/drawn"
data="$tmp/largest" measure train-largest
data="$tmp/drawn" measure train-drawn
rm -rf "$tmp"
