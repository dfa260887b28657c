#!/usr/bin/env bash
# Submits canopy's scale-out chain to Slurm (issue 12 item 4; README "Scale-out"):
#
#   ingest array (--shard i/N) -> ingest join -> canon array (--shard i/N) -> canon join
#
# each step `afterok` on the one before (a failed shard stops the chain: its dependants are
# cancelled, `--kill-on-invalid-dep=yes`, never left pending). Bags are named relative to
# INPUT_ROOT, so every node records the same names whatever its mount point; the datasets and
# their caches (OUT/clouds.cache, OUT/canonical.cache) must be on one filesystem all nodes see.
#
# Settings (environment):
#   PIPELINE    the pipeline file (required)
#   INPUT_ROOT  the folder of bags, on the shared filesystem (required)
#   OUT         where clouds/ and canonical/ go (required)
#   SHARDS      array size of both arrays (default 4)
#   CANOPY_BIN  folder of canopy-ingest and canopy-canon (default: found on PATH)
#   LOGS        job logs (default OUT/logs)
#   SBATCH_ARGS extra sbatch arguments for every job (partition, account, time...)
#   WAIT=1      block until the last job ends; exit 0 only if it COMPLETED
#
# Prints the four job ids, one per line.
set -euo pipefail

: "${PIPELINE:?set PIPELINE to the pipeline file}"
: "${INPUT_ROOT:?set INPUT_ROOT to the folder of bags}"
: "${OUT:?set OUT to the output folder}"
SHARDS="${SHARDS:-4}"
LOGS="${LOGS:-$OUT/logs}"
bin() { if [ -n "${CANOPY_BIN:-}" ]; then echo "$CANOPY_BIN/$1"; else command -v "$1"; fi; }
INGEST="$(bin canopy-ingest)"
CANON="$(bin canopy-canon)"
mkdir -p "$OUT" "$LOGS"
# shellcheck disable=SC2206
extra=(${SBATCH_ARGS:-})

submit() { # NAME DEPENDENCY ARRAY COMMAND: prints the job id
  local name="$1" dep="$2" array="$3" cmd="$4" args=()
  args+=(--parsable --job-name="canopy-$name" --cpus-per-task=1 --output="$LOGS/%x-%A_%a.out")
  [ -n "$dep" ] && args+=(--dependency="afterok:$dep" --kill-on-invalid-dep=yes)
  [ -n "$array" ] && args+=(--array="$array")
  [ "$name" = canon-join ] && [ "${WAIT:-0}" = 1 ] && args+=(--wait)
  sbatch "${args[@]}" "${extra[@]}" --wrap "$cmd" | cut -d';' -f1
}

q() { printf '%q' "$1"; }
last=$((SHARDS - 1))
common_ingest="$(q "$INGEST") --pipeline $(q "$PIPELINE") -o $(q "$OUT/clouds") --quiet"
common_canon="$(q "$CANON") --pipeline $(q "$PIPELINE") -o $(q "$OUT/canonical") $(q "$OUT/clouds") --quiet"

# Inside the job, $SLURM_ARRAY_TASK_ID is the shard index (single quotes: expanded there).
j1=$(submit ingest "" "0-$last" "$common_ingest --input-root $(q "$INPUT_ROOT") --jobs 1 --shard \$SLURM_ARRAY_TASK_ID/$SHARDS")
echo "$j1"
j2=$(submit ingest-join "$j1" "" "$common_ingest --join")
echo "$j2"
j3=$(submit canon "$j2" "0-$last" "$common_canon --shard \$SLURM_ARRAY_TASK_ID/$SHARDS")
echo "$j3"
# With WAIT=1 this sbatch blocks until the job ends and exits with its status.
j4=$(submit canon-join "$j3" "" "$common_canon --join")
echo "$j4"
if [ "${WAIT:-0}" = 1 ]; then
  # sbatch --wait returns 0 for a job cancelled while pending (a failed step upstream): ask.
  state="$(scontrol show job "$j4" -o | grep -o 'JobState=[A-Z_]*' | cut -d= -f2)"
  if [ "$state" != COMPLETED ]; then
    echo "slurm-array: the chain did not complete: the canon join (job $j4) is $state" >&2
    exit 1
  fi
fi
