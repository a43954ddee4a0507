#!/bin/sh
# facesolve on a real Slurm (issue 19's engine test; docs/farm.md, docs/benchmarks.md "Farm").
#
# As root on a Debian 12 machine: installs Debian's slurm-wlm and munge, starts munged and a
# single-node slurmctld + slurmd on this machine (config and state in $WORK, nothing in
# /etc/slurm), then
#   1. solves a 12-frame synthetic stereo shoot in one process (the reference, timed);
#   2. submits it with `facesolve farm submit --engine slurm --chunk 4` (prepare, an array of
#      3 chunk tasks, merge), waits, and compares the merged solved.json with the reference
#      (0.01 deg / 0.01 mm per frame, benchmarks/farm/compare.py);
#   3. submits it again into a fresh run, cancels the middle chunk task with scancel once it
#      has finished one frame, checks that `facesolve farm status` lists the lost frames,
#      runs `facesolve farm resubmit`, waits, and checks that the run completes and again
#      equals the reference.
# Stops the daemons it started on exit. Not part of `cargo test` (needs root and minutes).
#
#   FACESOLVE=target/debug/facesolve WORK=/tmp/facesolve-slurm benchmarks/farm/slurm.sh
set -eu

here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
WORK=${WORK:-/tmp/facesolve-slurm}
FACESOLVE=${FACESOLVE:-$repo/target/debug/facesolve}
FRAMES=${FRAMES:-12}
CHUNK=${CHUNK:-4}
# Optional: a keyframe interval for both runs (default: the solve's, 12).
KEYFRAMES=${KEYFRAMES:-}
opts=""
[ -z "$KEYFRAMES" ] || opts="--keyframe-interval $KEYFRAMES"
FACESOLVE=$(cd "$(dirname "$FACESOLVE")" && pwd)/$(basename "$FACESOLVE")
[ -x "$FACESOLVE" ] || { echo "no facesolve binary at $FACESOLVE (cargo build, or set FACESOLVE)" >&2; exit 2; }
[ "$(id -u)" = 0 ] || { echo "run as root (installs packages, starts daemons)" >&2; exit 2; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y slurm-wlm munge
fi

rm -rf "$WORK"
mkdir -p "$WORK/state" "$WORK/spool"
host=$(hostname -s)
cpus=$(nproc)
mem=$(awk '/MemTotal/ {print int($2 / 1024 / 2)}' /proc/meminfo)
export SLURM_CONF="$WORK/slurm.conf"
cat > "$SLURM_CONF" <<CONF
ClusterName=facesolve
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
StateSaveLocation=$WORK/state
SlurmdSpoolDir=$WORK/spool
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/slurmctld.log
SlurmdLogFile=$WORK/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
MinJobAge=3600
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF

# munged as the munge user, with the key the package made.
mkdir -p /run/munge /var/lib/munge /var/log/munge
chown munge:munge /run/munge /var/lib/munge /var/log/munge
[ -s /etc/munge/munge.key ] || { mungekey --create 2>/dev/null || /usr/sbin/create-munge-key; }
started_munge=""
if ! munge -n >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged
    started_munge=yes
fi
munge -n | unmunge >/dev/null

cleanup() {
    [ -f "$WORK/slurmd.pid" ] && kill "$(cat "$WORK/slurmd.pid")" 2>/dev/null || true
    [ -f "$WORK/slurmctld.pid" ] && kill "$(cat "$WORK/slurmctld.pid")" 2>/dev/null || true
    [ -n "$started_munge" ] && [ -f /run/munge/munged.pid ] && kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true
}
trap cleanup EXIT
/usr/sbin/slurmctld
# Tasks inherit slurmd's niceness: the farm runs niced, like the one-process run below.
nice -n 15 /usr/sbin/slurmd
for _ in $(seq 60); do
    sinfo -h -o %T 2>/dev/null | grep -q idle && break
    sleep 1
done
sinfo
sinfo -h -o %T | grep -q idle || { echo "the Slurm node did not come up; see $WORK/*.log" >&2; exit 1; }

now() { date +%s.%N; }
secs() { echo "$2 - $1" | bc; }

# The shoot, and the one-process reference.
shoot="$WORK/shoot"
nice -n 15 "$FACESOLVE" synth --frames "$FRAMES" --seed 19 --size 480x360 --shutter-samples 1 --out "$shoot" >/dev/null
t0=$(now)
# shellcheck disable=SC2086
nice -n 15 "$FACESOLVE" solve "$shoot/shoot.toml" --out "$WORK/one" $opts > "$WORK/one.log" 2>&1
t1=$(now)
one=$(secs "$t0" "$t1")
echo "one process: $FRAMES frames in $one s"

# Job ids from a submission's submitted.txt ("slurm prepare=1 chunks=2 merge=3").
job_id() { sed -n "s/.*$2=\([0-9]*\).*/\1/p" "$1"; }
job_state() { scontrol show job "$1" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | head -1; }
# Every job of a submission: id, name, state, run time.
job_times() {
    for id in $(sed 's/[a-z]*=//g' "$1/submitted.txt" | tr -cs '0-9' ' '); do
        scontrol show job -o "$id" | while read -r line; do
            echo "  $(echo "$line" | tr ' ' '\n' | grep -E '^(JobId|JobName|JobState|RunTime)=' | paste -sd' ')"
        done
    done
}
# Waits until none of the run's jobs is pending or running.
wait_idle() {
    while squeue -h -o %i | grep -q .; do sleep 2; done
}

# 2. Submit, wait, compare.
run="$WORK/farm"
t0=$(now)
# shellcheck disable=SC2086
"$FACESOLVE" farm submit "$shoot/shoot.toml" --out "$run" --engine slurm --chunk "$CHUNK" $opts
sub=$(ls -d "$run"/farm/*-slurm | tail -1)
merge=$(job_id "$sub/submitted.txt" merge)
wait_idle
t1=$(now)
farm=$(secs "$t0" "$t1")
job_times "$sub"
"$FACESOLVE" farm status "$run"
echo "farm (slurm, chunks of $CHUNK): $FRAMES frames in $farm s"
python3 "$here/compare.py" "$WORK/one/solved.json" "$run/solved.json"
echo "frames per hour: one process $(echo "3600 * $FRAMES / $one" | bc), farm $(echo "3600 * $FRAMES / $farm" | bc)"

# 3. Cancel the middle chunk task after its first frame, resubmit, complete.
run="$WORK/killed"
# shellcheck disable=SC2086
"$FACESOLVE" farm submit "$shoot/shoot.toml" --out "$run" --engine slurm --chunk "$CHUNK" $opts
sub=$(ls -d "$run"/farm/*-slurm | tail -1)
chunks=$(job_id "$sub/submitted.txt" chunks)
merge=$(job_id "$sub/submitted.txt" merge)
victim=$((1 + CHUNK))
victim_file=$(printf '%s/frames/%04d.json' "$run" "$victim")
while [ ! -f "$victim_file" ]; do
    [ "$(job_state "${chunks}_1")" = RUNNING ] || [ "$(job_state "${chunks}_1")" = PENDING ] || {
        echo "chunk task ${chunks}_1 ended before frame $victim was written" >&2; exit 1; }
    sleep 1
done
scancel "${chunks}_1"
echo "cancelled ${chunks}_1 after frame $victim"
wait_idle
job_times "$sub"
"$FACESOLVE" farm status "$run"
missing=$("$FACESOLVE" farm status "$run" --json | python3 -c 'import json,sys; print(len(json.load(sys.stdin)["missing"]))')
[ "$missing" -gt 0 ] || { echo "the cancelled task lost no frame?" >&2; exit 1; }
[ ! -f "$run/solved.json" ] || { echo "solved.json was merged although a chunk was cancelled" >&2; exit 1; }
"$FACESOLVE" farm resubmit "$run"
wait_idle
job_times "$(ls -d "$run"/farm/*-slurm | tail -1)"
"$FACESOLVE" farm status "$run"
"$FACESOLVE" farm status "$run" --json | python3 -c '
import json, sys
s = json.load(sys.stdin)
ok = not s["missing"] and s["merged"]
print("resubmitted run complete" if ok else "resubmitted run NOT complete")
sys.exit(0 if ok else 1)'
python3 "$here/compare.py" "$WORK/one/solved.json" "$run/solved.json"
echo "slurm test passed"
