#!/bin/bash
# Give a benchmark the cores: lower the scheduling weight of every other session's autogroup
# (the kernel groups tasks per session, so per-process nice does not reach across sessions).
# Usage: benchmarks/quiet.sh && BENCHMARK...   (root; the benchmark runs in the caller's session)
mine=$(cut -d' ' -f1 /proc/self/autogroup)
for d in /proc/[0-9]*; do
  g=$(cut -d' ' -f1 $d/autogroup 2>/dev/null) || continue
  [ -n "$g" ] && [ "$g" != "$mine" ] && echo 19 > $d/autogroup 2>/dev/null
done
# And give the benchmark's own session the normal weight back (another session's quiet.sh
# lowered it to 19 if this session existed then).
echo 0 > /proc/self/autogroup 2>/dev/null
true
