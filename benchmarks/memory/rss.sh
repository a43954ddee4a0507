#!/usr/bin/env bash
# Issue 18's bounded-memory bar: peak RSS of `facesolve synth` and `facesolve solve` against the
# frame count, small plates. Besides /usr/bin/time's peak, a sampler writes the process's RSS
# and the number of finished frames every 2 s (RSS_LOG), so growth within one run shows.
# Usage: benchmarks/memory/rss.sh synth N OUT            (OUT: the shoot directory, created)
#        benchmarks/memory/rss.sh solve SHOOT_DIR RUN [solve options...]
# Prints one line: what, frames, peak RSS (kB), wall (s). One thread (RAYON_NUM_THREADS=1),
# so the figures do not depend on the machine's core count.
set -euo pipefail
bin="${FACESOLVE:-${CARGO_TARGET_DIR:-target}/debug/facesolve}"
what="$1"
shift
export RAYON_NUM_THREADS=1
log="${RSS_LOG:-/dev/null}"

sample() {
    # $1: pid, $2: directory whose entries count the finished frames, $3: the name pattern of
    # one finished frame's file (synth: plates/CAM/plate.NNNN.png, one camera counted; solve:
    # frames/NNNN.json)
    while kill -0 "$1" 2>/dev/null; do
        local pid child rss n
        # The deepest descendant: under /usr/bin/time, `facesolve synth` runs facesolve-synth.
        pid="$1"
        while child=$(pgrep -P "$pid" -n); do pid="$child"; done
        rss=$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo 0)
        n=$(find "$2" -maxdepth 1 -name "$3" 2>/dev/null | wc -l || true)
        echo "$(date +%s) $rss $n" >>"$log"
        sleep 2
    done
}

case "$what" in
synth)
    n="$1" out="$2"
    /usr/bin/time -v -o "$out.time" "$bin" synth --frames "$n" --seed 1 --size 96x72 \
        --shutter-samples 1 --supersample 1 --vertex-albedo --out "$out" >/dev/null 2>&1 &
    job=$!
    # Frames finished: the first camera's PNG plates (each frame's plates are written together).
    sample "$job" "$out/plates/cam0" 'plate.*.png' &
    wait "$job"
    frames="$n"
    timefile="$out.time"
    ;;
solve)
    shoot="$1" run="$2"
    shift 2
    /usr/bin/time -v -o "$run.time" "$bin" solve "$shoot/shoot.toml" --out "$run" "$@" \
        >/dev/null 2>"$run.solve.log" &
    job=$!
    sample "$job" "$run/frames" '*.json' &
    wait "$job"
    frames=$(find "$run/frames" -name '*.json' | wc -l)
    timefile="$run.time"
    ;;
*)
    echo "usage: $0 synth N OUT | solve SHOOT_DIR RUN [options]" >&2
    exit 2
    ;;
esac
rss=$(awk '/Maximum resident set size/ {print $NF}' "$timefile")
wall=$(awk '/Elapsed \(wall clock\)/ {print $NF}' "$timefile" |
    awk -F: '{ if (NF == 3) print $1*3600 + $2*60 + $3; else print $1*60 + $2 }')
echo "$what frames=$frames peak_rss_kb=$rss wall_s=$wall"
