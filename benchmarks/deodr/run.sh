#!/usr/bin/env bash
# Renderer benchmark against DEODR 0.2.3 in the same run (docs/benchmarks.md, "Renderer"):
# the Rust example renders the canonical face mesh and exports the scene, then DEODR renders
# the same mesh, texture, camera and resolution. Usage:
#   benchmarks/deodr/run.sh [canonical-face-model.obj]
# The mesh defaults to the copy scripts/fetch-assets.sh caches. RUNS sets the repetitions.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
cache=${FACESOLVE_CACHE:-$HOME/.cache/facesolve}
obj=${1:-$cache/assets/canonical-face-model.obj}
runs=${RUNS:-15}
[ -f "$obj" ] || { echo "run.sh: $obj not found; run scripts/fetch-assets.sh" >&2; exit 1; }

venv=${DEODR_VENV:-$cache/venv-deodr}
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import deodr, trimesh" 2>/dev/null; then
    python3 -m venv "$venv"
    # trimesh and typing_extensions are undeclared dependencies of deodr 0.2.3.
    "$venv/bin/pip" install -q deodr==0.2.3 typing_extensions trimesh
fi

(cd "$root" && cargo build -q --release --example render_bench)
bin=${CARGO_TARGET_DIR:-$root/target}/release/examples/render_bench
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
"$bin" "$obj" --runs "$runs" --export "$work/scene.json" --json "$work/ours.json"
"$venv/bin/python" "$here/bench.py" "$work/scene.json" --runs "$runs" --json "$work/deodr.json"
python3 - "$work/ours.json" "$work/deodr.json" <<'PY'
import json, sys
o = json.load(open(sys.argv[1])); d = json.load(open(sys.argv[2]))
print(f"{'figure':<34}{'ours wall ms':>13}{'ours CPU ms':>12}{'DEODR wall ms':>14}{'DEODR CPU ms':>13}{'wall ratio':>11}")
def row(name, ow, oc, dw, dc):
    print(f"{name:<34}{ow:>13.2f}{oc:>12.2f}{dw:>14.2f}{dc:>13.2f}{dw / ow:>10.2f}x")
row("forward render", o["forward_ms"], o["forward_cpu_ms"], d["forward_ms"], d["forward_cpu_ms"])
row("VJP vs DEODR backward", o["vjp_ms"], o["vjp_cpu_ms"], d["backward_ms"], d["backward_cpu_ms"])
row("render+20 tangents vs 20 backward", o["render_tangents_20_ms"], o["render_tangents_20_cpu_ms"],
    20 * d["backward_ms"], 20 * d["backward_cpu_ms"])
print(f"tangent images for 40 parameters: {o['tangent_bytes_40'] / 1e6:.1f} MB; "
      f"peak RSS {o.get('peak_rss_mb', float('nan')):.1f} MB; covered pixels ours {o['covered_pixels']}, DEODR {d['covered_pixels']}")
PY
