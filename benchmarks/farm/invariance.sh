#!/bin/sh
# Chunk invariance without a farm engine (docs/farm.md, "Chunk invariance"): a 12-frame
# synthetic stereo shoot solved in one process, then as chunks of 6 and of 4 run at once into
# one run directory each (prepare first, merge last, as a farm job runs them), each merged
# solved.json compared with the one-process one (benchmarks/farm/compare.py, 0.01 deg /
# 0.01 mm). Prints wall times. Minutes on 2 cores; not part of `cargo test`.
#
#   FACESOLVE=target/debug/facesolve WORK=/tmp/facesolve-invariance benchmarks/farm/invariance.sh
set -eu
here=$(cd "$(dirname "$0")" && pwd)
F=${FACESOLVE:-$here/../../target/debug/facesolve}
WORK=${WORK:-/tmp/facesolve-invariance}
mkdir -p "$WORK"
cd "$WORK"
S=$WORK/shoot12/shoot.toml
[ -f "$S" ] || nice -n 15 "$F" synth --frames 12 --seed 19 --size 480x360 --shutter-samples 1 --out "$WORK/shoot12" >/dev/null
t() { date +%s.%N; }
rm -rf runs/inv-*
s=$(t); nice -n 15 "$F" solve "$S" --out runs/inv-whole > logs-inv-whole.txt 2>&1; e=$(t); echo "whole $(echo "$e - $s" | bc)"
status=0
for c in 6 4; do
  s=$(t)
  nice -n 15 "$F" solve "$S" --out runs/inv-c$c --prepare > logs-inv-c$c-prepare.txt 2>&1
  p=$(t)
  pids=""
  a=1
  while [ $a -le 12 ]; do
    b=$((a + c - 1))
    nice -n 15 "$F" solve "$S" --out runs/inv-c$c --frames $a-$b > logs-inv-c$c-$a.txt 2>&1 &
    pids="$pids $!"
    a=$((b + 1))
  done
  # shellcheck disable=SC2086
  wait $pids
  nice -n 15 "$F" solve "$S" --out runs/inv-c$c --merge > logs-inv-c$c-merge.txt 2>&1
  e=$(t); echo "chunk $c total $(echo "$e - $s" | bc) prepare $(echo "$p - $s" | bc)"
  python3 "$here/compare.py" runs/inv-whole/solved.json runs/inv-c$c/solved.json || status=1
done
exit $status
