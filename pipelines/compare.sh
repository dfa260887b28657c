#!/usr/bin/env bash
# The seen / novel comparison of README "Seen and novel scenes" (issue 11 "Build" 4), in one
# command: bags of seen and novel task layouts (canopy-synth), one clouds dataset each, then for
# each canonicalization (none, translation, pca so3, pca so2, learned so3) a canonical dataset, a
# run with the same [train] budget, and canopy-eval on the seen validation episodes and on every
# novel episode, plain, under SE(3) and under SO(2) motions. Prints a markdown table (also written
# to <output_dir>/compare.md) with the wall time.
#
#   pipelines/compare.sh [PIPELINE]          # default pipelines/compare.toml
#   SEEN=60 NOVEL=20 STEPS=1000 pipelines/compare.sh   # the defaults; STEPS overrides [train] steps
#
# Binaries come from $CARGO_TARGET_DIR/release (built here with `cargo build --release --bins`),
# or from CANOPY_BIN when set (prebuilt binaries: nothing is built, so a long comparison does not
# pick up binaries a later build replaces).
set -euo pipefail
cd "$(dirname "$0")/.."
PIPELINE="${1:-pipelines/compare.toml}"
SEEN="${SEEN:-60}"
NOVEL="${NOVEL:-20}"
TARGET="${CARGO_TARGET_DIR:-target}"
if [ -n "${CANOPY_BIN:-}" ]; then
  BIN="$CANOPY_BIN"
else
  cargo build --release --bins --quiet
  BIN="$TARGET/release"
fi
OUT="$(sed -n 's/^output_dir *= *"\(.*\)"/\1/p' "$PIPELINE")"
start=$(date +%s)
mkdir -p "$OUT/pipelines"

# One pipeline file per variant: the base with its two `# variant` lines set (and [train] steps
# from STEPS when given).
variant_file() { # name estimator group rotation
  local f="$OUT/pipelines/$1.toml"
  sed -e "s/^estimator = .*# variant/estimator = \"$2\"\ngroup = \"$3\"/" \
      -e "s/^rotation = .*# variant/rotation = \"$4\"\ngroup = \"$3\"/" \
      "$PIPELINE" > "$f"
  if [ -n "${STEPS:-}" ]; then sed -i "s/^steps = .*/steps = $STEPS/" "$f"; fi
  echo "$f"
}

for layout in seen novel; do
  n=$SEEN; seed=1; [ "$layout" = novel ] && { n=$NOVEL; seed=2; }
  if [ ! -d "$OUT/bags/$layout" ]; then
    "$BIN/canopy-synth" --out "$OUT/bags/$layout" --episodes "$n" --seed "$seed" \
      --layout "$layout" --target-marker --quiet
  fi
  "$BIN/canopy-ingest" --pipeline "$PIPELINE" -o "$OUT/clouds/$layout" "$OUT/bags/$layout" --quiet
done

VARIANTS="none:none:so3:precomputed translation:translation:so3:precomputed pca-so3:pca:so3:precomputed pca-so2:pca:so2:precomputed learned-so3:none:so3:learned"
for v in $VARIANTS; do
  IFS=: read -r name est group rot <<< "$v"
  p="$(variant_file "$name" "$est" "$group" "$rot")"
  d="$OUT/$name"
  for layout in seen novel; do
    "$BIN/canopy-canon" --pipeline "$p" -o "$d/canonical-$layout" "$OUT/clouds/$layout" --quiet
  done
  if [ -f "$d/run/run.json" ]; then
    "$BIN/canopy-train" --resume "$d/run" --quiet
  else
    "$BIN/canopy-train" --pipeline "$p" -o "$d/run" "$d/canonical-seen" --quiet
  fi
  for tr in se3 so2; do
    "$BIN/canopy-eval" "$d/run" "$d/canonical-seen" --episodes val --transform "$tr" \
      --pipeline "$p" -o "$d/seen-$tr.json" --quiet
    "$BIN/canopy-eval" "$d/run" "$d/canonical-novel" --episodes all --transform "$tr" \
      --pipeline "$p" -o "$d/novel-$tr.json" --quiet
  done
done

python3 - "$OUT" "$(( $(date +%s) - start ))" $VARIANTS <<'PY' | tee "$OUT/compare.md"
import json, sys
out, wall, variants = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
def load(name, part):
    with open(f"{out}/{name}/{part}.json") as f:
        return json.load(f)
def fmt(x, d=1):
    return "–" if x is None else f"{x:.{d}f}"
print("| variant | seen pos mm / rot deg | novel pos mm / rot deg | novel / seen (pos, rot) "
      "| SE(3) ratio seen (pos, rot) | SE(3) ratio novel | SO(2) ratio novel | train s |")
print("|---|---|---|---|---|---|---|---|")
for v in variants:
    name = v.split(":")[0]
    seen, novel = load(name, "seen-se3"), load(name, "novel-se3")
    so2 = load(name, "novel-so2")
    s, n = seen["overall"], novel["overall"]
    keys = ("position_error_mm", "rotation_error_deg")
    grow = [n[k] / s[k] if s[k] else None for k in keys]
    # The run's own training time (metrics.csv `elapsed_s` of its last step: a resumed run
    # counts every part, a finished one is not re-timed).
    with open(f"{out}/{name}/run/metrics.csv") as f:
        last = f.read().strip().splitlines()[-1].split(",")
    secs = f"{float(last[5]):.0f}"
    r = lambda e: ", ".join(fmt(e["ratio"][k], 2) for k in keys)
    print(f"| {name} | {fmt(s[keys[0]])} / {fmt(s[keys[1]])} | {fmt(n[keys[0]])} / {fmt(n[keys[1]])} "
          f"| {', '.join(fmt(g, 2) for g in grow)} | {r(seen)} | {r(novel)} | {r(so2)} | {secs} |")
print(f"\nSeen: {out}/bags/seen validation episodes; novel: every episode of {out}/bags/novel. "
      f"Wall time of the whole command: {wall} s.")
PY
