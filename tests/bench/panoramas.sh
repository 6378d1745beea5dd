#!/usr/bin/env bash
# Benchmark: render + detect over valid_seen and valid_unseen (about 170k
# views) with the proxy renderer and the oracle; prints views/s and peak RSS.
#
#   tests/bench/panoramas.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-${ALFRED_DATA:-}}
layouts=${2:-${ALFRED_LAYOUTS:-}}
if [ ! -d "$data" ] || [ ! -d "$layouts" ]; then
  echo "usage: $0 DATA_ROOT LAYOUTS (or set ALFRED_DATA and ALFRED_LAYOUTS): ALFRED's json_2.1.0 tree and its layouts folder (README, 'The real dataset')" >&2
  exit 1
fi
cargo build --release --quiet
out=$(mktemp -d)
/usr/bin/time -f "peak RSS %M KB, %e s wall" target/release/alfred-prep panoramas -q --data "$data" \
  --layouts "$layouts" --splits valid_seen,valid_unseen --out "$out"
rm -rf "$out"
