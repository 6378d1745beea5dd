#!/usr/bin/env bash
# Benchmark: render + detect over valid_seen and valid_unseen (about 170k
# views) with the proxy renderer and the oracle; prints views/s and peak RSS.
#
#   tests/bench/panoramas.sh [DATA_ROOT] [LAYOUTS]
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-/tmp/alfred-bench/json_2.1.0}
layouts=${2:-../shared/alfred/layouts}
if [ ! -d "$data" ]; then
  mkdir -p /tmp/alfred-bench
  tar -I zstd -xf ../shared/alfred/json_2.1.0.tar.zst -C /tmp/alfred-bench
fi
cargo build --release --quiet
out=$(mktemp -d)
/usr/bin/time -f "peak RSS %M KB, %e s wall" target/release/alfred-prep panoramas -q --data "$data" \
  --layouts "$layouts" --splits valid_seen,valid_unseen --out "$out"
rm -rf "$out"
