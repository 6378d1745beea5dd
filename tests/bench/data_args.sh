# Sourced by the bench scripts: DATA_ROOT [LAYOUTS] from the arguments or
# ALFRED_DATA / ALFRED_LAYOUTS (set need_layouts=1 before sourcing to
# require the layouts folder too), then the release build, as $bin.
data=${1:-${ALFRED_DATA:-}}
layouts=${2:-${ALFRED_LAYOUTS:-}}
if [ ! -d "$data" ] || { [ "${need_layouts:-0}" = 1 ] && [ ! -d "$layouts" ]; }; then
  if [ "${need_layouts:-0}" = 1 ]; then
    echo "usage: $0 DATA_ROOT LAYOUTS (or set ALFRED_DATA and ALFRED_LAYOUTS): ALFRED's json_2.1.0 tree and its layouts folder (README, 'The real dataset')" >&2
  else
    echo "usage: $0 DATA_ROOT (or set ALFRED_DATA): ALFRED's json_2.1.0 tree (README, 'The real dataset')" >&2
  fi
  exit 1
fi
cargo build --release --quiet
bin=${CARGO_TARGET_DIR:-target}/release/alfred-prep
