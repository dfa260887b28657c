#!/usr/bin/env bash
# A real Slurm run of pipelines/slurm-array.sh on this machine (issue 12 item 4): installs
# Debian's slurm-wlm and munge if missing, starts a one-node cluster (munged, slurmctld,
# slurmd; as root), submits the chain over data_samples/bags with SHARDS shards, waits for it,
# and checks that the joined clouds and canonical datasets equal a single-machine run's data/
# and meta/ byte for byte. Stops the daemons it started. Needs root and the release binaries
# (CANOPY_BIN, default $CARGO_TARGET_DIR/release or target/release).
#
#   sudo tests/slurm/run_local_slurm.sh            # SHARDS=4 by default
set -euo pipefail

repo="$(cd "$(dirname "$0")/../.." && pwd)"
CANOPY_BIN="${CANOPY_BIN:-${CARGO_TARGET_DIR:-$repo/target}/release}"
SHARDS="${SHARDS:-4}"
[ "$(id -u)" = 0 ] || { echo "run_local_slurm: needs root (installs packages, starts daemons)" >&2; exit 2; }
for b in canopy-ingest canopy-canon; do
  [ -x "$CANOPY_BIN/$b" ] || { echo "run_local_slurm: $CANOPY_BIN/$b missing: cargo build --release" >&2; exit 2; }
done
t0=$(date +%s)
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  echo "== installing slurm-wlm munge"
  # Stale package lists on a fresh machine: update once and retry.
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null ||
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null; }
fi
echo "== $(slurmctld -V), $(munged -V 2>&1 | head -1)"

W="$(mktemp -d /tmp/canopy-slurm.XXXXXX)"
started=()
# Running: the process exists and is not a zombie.
running() { [ -r "/proc/$1/stat" ] && ! grep -q '^[0-9]* ([^)]*) Z' "/proc/$1/stat"; }
cleanup() {
  for p in "${started[@]}"; do kill "$p" 2>/dev/null || true; done
  # slurmctld takes a few seconds to save its state and exit: wait (at most 20 s).
  for _ in $(seq 40); do
    alive=0
    for p in "${started[@]}"; do running "$p" && alive=1; done
    [ "$alive" = 0 ] && return
    sleep 0.5
  done
  echo "run_local_slurm: daemons ${started[*]} still running" >&2
}
trap cleanup EXIT

# munge: a key (the package's, or a new one) and a daemon, unless one answers already.
if ! munge -n </dev/null >/dev/null 2>&1; then
  [ -s /etc/munge/munge.key ] || { dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null; }
  chown munge:munge /etc/munge/munge.key; chmod 400 /etc/munge/munge.key
  mkdir -p /run/munge /var/log/munge /var/lib/munge; chown munge:munge /run/munge /var/log/munge /var/lib/munge
  runuser -u munge -- /usr/sbin/munged
  sleep 1; started+=("$(cat /run/munge/munged.pid)")
fi
munge -n </dev/null | unmunge >/dev/null && echo "== munge ok"

node="$(hostname -s)"
mkdir -p "$W/state" "$W/spool"
export SLURM_CONF="$W/slurm.conf"
cat >"$SLURM_CONF" <<CONF
ClusterName=canopy-local
SlurmctldHost=$node
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
StateSaveLocation=$W/state
SlurmdSpoolDir=$W/spool
SlurmctldPidFile=$W/slurmctld.pid
SlurmdPidFile=$W/slurmd.pid
SlurmctldLogFile=$W/slurmctld.log
SlurmdLogFile=$W/slurmd.log
NodeName=$node CPUs=2 State=UNKNOWN
PartitionName=canopy Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
slurmctld -i; sleep 1; started+=("$(cat "$W/slurmctld.pid")")
slurmd; sleep 1; started+=("$(cat "$W/slurmd.pid")")
for _ in $(seq 30); do
  state="$(sinfo -h -N -o %t 2>/dev/null || true)"
  [ "$state" = idle ] && break
  sleep 1
done
echo "== cluster up: node $node $(sinfo -h -N -o '%t %c CPUs')"

# The single-machine run of the same bags and pipeline first, at the path the cluster run
# will use and then moved aside: meta/canon.json records the input dataset's path as given.
out="$W/run"
ref="$W/single"
"$CANOPY_BIN/canopy-ingest" --pipeline "$repo/pipelines/sample.toml" -o "$out/clouds" \
  --input-root "$repo/data_samples/bags" --quiet | sed 's/^/-- single: /'
"$CANOPY_BIN/canopy-canon" --pipeline "$repo/pipelines/sample.toml" -o "$out/canonical" \
  "$out/clouds" --quiet | sed 's/^/-- single: /'
mv "$out" "$ref"

# The chain, as a lab would submit it.
t1=$(date +%s)
ids="$(PIPELINE="$repo/pipelines/sample.toml" INPUT_ROOT="$repo/data_samples/bags" OUT="$out" \
  SHARDS="$SHARDS" CANOPY_BIN="$CANOPY_BIN" WAIT=1 "$repo/pipelines/slurm-array.sh")" || {
  echo "== chain FAILED"; tail -n 20 "$out"/logs/* "$W/slurmctld.log" >&2; exit 1; }
t2=$(date +%s)
echo "== chain done in $((t2 - t1)) s, jobs: $(echo "$ids" | tr '\n' ' ')"
for f in "$out"/logs/*; do echo "-- $(basename "$f"): $(grep -v '^$' "$f" | tail -n 1)"; done

status=0
for ds in clouds canonical; do
  for part in data meta; do
    if diff -r "$out/$ds/$part" "$ref/$ds/$part" >/dev/null; then
      echo "== $ds/$part: identical ($(find "$out/$ds/$part" -type f | wc -l) files, $(du -sb "$out/$ds/$part" | cut -f1) bytes)"
    else
      echo "== $ds/$part: DIFFERS"; diff -rq "$out/$ds/$part" "$ref/$ds/$part" || true; status=1
    fi
  done
done
# A failed shard stops the chain: a truncated bag fails its ingest task, and every later job is
# cancelled (`afterok` + --kill-on-invalid-dep), so no dataset appears and the wait fails.
bad="$W/bad-bags"
mkdir -p "$bad"
cp "$repo/data_samples/bags/episode_001.mcap" "$bad/"
head -c 4096 "$repo/data_samples/bags/episode_003.mcap" >"$bad/truncated.mcap"
t3=$(date +%s)
if PIPELINE="$repo/pipelines/sample.toml" INPUT_ROOT="$bad" OUT="$W/bad-run" SHARDS=2 \
  CANOPY_BIN="$CANOPY_BIN" WAIT=1 "$repo/pipelines/slurm-array.sh" >/dev/null 2>&1; then
  echo "== failed shard: the chain went on (WRONG)"; status=1
elif [ -e "$W/bad-run/clouds/meta/info.json" ] || [ -e "$W/bad-run/canonical/meta/info.json" ]; then
  echo "== failed shard: a dataset was written (WRONG)"; status=1
else
  echo "== failed shard: chain stopped after $(( $(date +%s) - t3 )) s, no dataset written; $(grep -h FAILED "$W"/bad-run/logs/* | head -1 | cut -c1-160)"
fi
echo "== total $(( $(date +%s) - t0 )) s"
[ "$status" = 0 ] && echo "== PASS: the Slurm chain ($SHARDS + 1 + $SHARDS + 1 jobs) equals the single-machine run"
[ "$status" = 0 ] && rm -rf "$W"
exit "$status"
