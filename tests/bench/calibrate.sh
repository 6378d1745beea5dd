#!/usr/bin/env bash
# Benchmark: `calibrate` fitting the size table and the scene atlas on the
# train split, and on every other of its task folders, printing each run's
# time, episodes/s and peak RSS. The atlas is fitted a few floor plans at
# a time, each plan's observations read, fitted and let go, so doubling
# the episodes does not double the peak.
#
#   tests/bench/calibrate.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
#
# Each run takes about a minute on two cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# Half of train: every other task folder, linked.
mkdir -p "$tmp/half/train"
n=0
for d in "$data"/train/*/; do
  n=$((n + 1))
  if [ $((n % 2)) = 0 ]; then ln -s "$(cd "$d" && pwd)" "$tmp/half/train/"; fi
done
measure() {  # name, data root
  local name=$1 root=$2
  local episodes; episodes=$(find -L "$root/train" -name traj_data.json | wc -l)
  /usr/bin/time -f "%e %M" -o "$tmp/time" "$bin" calibrate -q --data "$root" --layouts "$layouts" \
    --out "$tmp/$name.json" --atlas-out "$tmp/$name.atlas.zst" > /dev/null 2> "$tmp/$name.log" \
    || { cat "$tmp/$name.log" >&2; exit 1; }
  read -r secs kb < "$tmp/time"
  awk -v n="$name" -v s="$secs" -v kb="$kb" -v e="$episodes" \
    'BEGIN { printf "calibrate, %-11s %5d episodes %7.1f s %6.0f episodes/s  peak RSS %5.0f MB\n", n, e, s, e / s, kb / 1024 }'
}
measure train "$data"
measure half-train "$tmp/half"
