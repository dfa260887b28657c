#!/usr/bin/env bash
# Peak RSS of canopy-ingest and canopy-canon on long generated bags (issue 12 item 5; README
# "Long bags"). Makes, in WORK (never in the repository):
#   - a 30-minute bag: 10 Hz camera, 32x24, colour (the one tests/it/long_bag.rs makes; 18 MB),
#     converted with pipelines/long-bag.toml (64 points);
#   - a >= 2 GB bag: 140 s, 10 Hz, 640x480, colour, uncompressed (2.15 GB; ~10-15 min to
#     render on 2 cores), converted with pipelines/sample.toml at n_points = 1024;
# then runs each stage under /usr/bin/time -v and prints its peak RSS and wall time.
#
#   benches/long_bag.sh [BIN_DIR [WORK]]
#
# BIN_DIR holds the binaries to measure (default $CARGO_TARGET_DIR/release, built here); pass
# another build's folder (e.g. one of the commit before streaming) to compare. The bags are
# made once per WORK (default $TMPDIR/canopy-long-bag) and reused.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
if [ $# -ge 1 ]; then
  BIN=$1
else
  export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/canopy-target}"
  cargo build --release --bin canopy-ingest --bin canopy-canon --bin canopy-synth
  BIN=$CARGO_TARGET_DIR/release
fi
WORK=${2:-${TMPDIR:-/tmp}/canopy-long-bag}
mkdir -p "$WORK"
SYNTH=$BIN/canopy-synth

if [ ! -f "$WORK/bag-30min/manifest.json" ]; then
  "$SYNTH" -o "$WORK/bag-30min" --format mcap --episodes 1 --seed 0 --width 32 --height 24 \
    --camera-hz 10 --duration-s 1800 --quiet --overwrite
fi
if [ ! -f "$WORK/bag-2gb/manifest.json" ]; then
  "$SYNTH" -o "$WORK/bag-2gb" --format mcap --episodes 1 --seed 0 --width 640 --height 480 \
    --camera-hz 10 --duration-s 140 --no-compression --quiet --overwrite
fi
sed -e 's/^n_points = 256$/n_points = 1024/' "$REPO/pipelines/sample.toml" > "$WORK/n1024.toml"

# measure NAME CMD...: peak RSS (KiB) and wall time of one run.
measure() {
  local name=$1
  shift
  /usr/bin/time -v "$@" 2> "$WORK/$name.time" > /dev/null || { cat "$WORK/$name.time"; exit 1; }
  printf '%-16s peak RSS %8s KiB, %8s wall\n' "$name" \
    "$(sed -n 's/.*Maximum resident set size (kbytes): //p' "$WORK/$name.time")" \
    "$(sed -n 's/.*Elapsed (wall clock) time (h:mm:ss or m:ss): //p' "$WORK/$name.time")"
}

for bag in 30min 2gb; do
  case $bag in
    30min) pipeline=$REPO/pipelines/long-bag.toml ;;
    2gb) pipeline=$WORK/n1024.toml ;;
  esac
  rm -rf "$WORK/clouds-$bag" "$WORK/clouds-$bag.cache" "$WORK/canonical-$bag" "$WORK/canonical-$bag.cache"
  echo "bag-$bag: $(du -sbL "$WORK/bag-$bag" | cut -f1) bytes"
  measure "ingest-$bag" "$BIN/canopy-ingest" -p "$pipeline" -o "$WORK/clouds-$bag" -q -j 1 "$WORK/bag-$bag"
  measure "canon-$bag" "$BIN/canopy-canon" -p "$pipeline" -o "$WORK/canonical-$bag" -q "$WORK/clouds-$bag"
  grep -o '"total_frames": [0-9]*' "$WORK/canonical-$bag/meta/info.json"
done
