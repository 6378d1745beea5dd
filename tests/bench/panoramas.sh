#!/usr/bin/env bash
# Benchmark: render + detect over valid_seen and valid_unseen (about 170k
# views) with the proxy renderer and the oracle; prints views/s and peak RSS.
#
#   tests/bench/panoramas.sh DATA_ROOT LAYOUTS   (or set ALFRED_DATA, ALFRED_LAYOUTS)
set -euo pipefail
cd "$(dirname "$0")/../.."
need_layouts=1
. tests/bench/data_args.sh
out=$(mktemp -d)
/usr/bin/time -f "peak RSS %M KB, %e s wall" "$bin" panoramas -q --data "$data" \
  --layouts "$layouts" --splits valid_seen,valid_unseen --out "$out"
rm -rf "$out"
