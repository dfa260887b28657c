#!/usr/bin/env bash
# The one ingest benchmark command (issue 13 item 1): makes its bags, runs canopy-ingest and the
# Python reference (rosbags + numpy + Open3D) on them as whole processes, and writes BENCHMARKS.md.
#
#   benches/ingest_e2e.sh            # quiet machine: 160-frame bags, 5 repetitions (~45 min, 3 GB in $TMPDIR)
#   benches/ingest_e2e.sh --quick    # smoke run: 12-frame bags, 1 repetition (~4 min)
#
# Extra arguments go to benches/ingest_e2e.py (--reps N, --out FILE). The reference's venv is
# cached in CANOPY_BENCH_VENV (default ~/.cache/canopy-bench-venv), versions pinned in
# benches/requirements.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/canopy-target}"

# Open3D imports only with libusb present (its wheel links it).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq libusb-1.0-0
fi
VENV="${CANOPY_BENCH_VENV:-$HOME/.cache/canopy-bench-venv}"
if [ ! -x "$VENV/bin/python" ]; then python3 -m venv "$VENV"; fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check -r benches/requirements.txt

cargo build --release --bin canopy-ingest --bin canopy-synth
# The FPS-alone table's bench, built here so that its run inside the timing script only runs it.
cargo bench --bench fps --no-run
exec "$VENV/bin/python" benches/ingest_e2e.py --bin "$CARGO_TARGET_DIR/release" \
  --fps-bench "$CARGO_TARGET_DIR" "$@"
