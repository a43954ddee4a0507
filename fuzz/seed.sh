#!/bin/sh
# Seed corpora for the fuzz targets, from the repository's own files and from what its own
# commands write (a two-frame synthetic shoot, the demo rig exported as a directory, a flow
# EXR). Usage: fuzz/seed.sh [FACESOLVE_BINARY]; writes fuzz/corpus/<target>/ (not committed).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
repo=$(dirname "$here")
bin=${1:-${CARGO_TARGET_DIR:-$repo/target}/debug/facesolve}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$bin" synth --frames 2 --size 96x72 --shutter-samples 1 --supersample 1 --vertex-albedo \
    --out "$work/shoot" >/dev/null
"$bin" rig export --out "$work/rig" >/dev/null
"$bin" flow "$work/shoot/plates/cam0/plate.0001.png" "$work/shoot/plates/cam0/plate.0002.png" \
    --preset ultrafast --out "$work/flow.exr" >/dev/null

c="$here/corpus"
mkdir -p "$c/shoot" "$c/chan" "$c/matchmove" "$c/obj" "$c/rig_dir" "$c/gltf" "$c/flow_exr" \
    "$c/plate" "$c/models_manifest"
cp "$work/shoot/shoot.toml" "$c/shoot/synth.toml"
cp "$work/shoot/matchmove.chan" "$work/shoot/artist_matchmove.chan" "$c/chan/"
cp "$work/shoot/matchmove.json" "$c/matchmove/"
# The malformed corpus (tests/malformed/) seeds every target with near-misses.
m="$repo/tests/malformed"
for f in "$m"/shoot/*.toml; do cp "$f" "$c/shoot/"; done
for f in "$m"/tracks/*.chan; do cp "$f" "$c/chan/"; done
for f in "$m"/tracks/*.json; do cp "$f" "$c/matchmove/"; done
for f in "$m"/rig/*.obj; do cp "$f" "$c/obj/"; done
for f in "$m"/gltf/*.gl*; do cp "$f" "$c/gltf/"; done
for f in "$m"/models/*.json; do cp "$f" "$c/models_manifest/"; done
# OBJ: the exported neutral and one blendshape (short ones: libFuzzer's -max_len applies).
cp "$work/rig/neutral.obj" "$c/obj/neutral.obj"
head -c 4000 "$work/rig/neutral.obj" > "$c/obj/neutral_head.obj"
# rig_dir: rig.toml NUL neutral.obj NUL shape.obj NUL jaw_weights.txt, a tiny rig in the
# exported rig's format.
printf 'name = "t"\nneutral = "neutral.obj"\n[jaw]\npivot = [0, 0, -0.1]\nweights = "jaw_weights.txt"\n[[blendshape]]\nname = "s"\nobj = "shape.obj"\n\0v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\0v 0 0 0.1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\0 0 0.5 1\n' \
    > "$c/rig_dir/tiny"
printf 'neutral = "neutral.obj"\n[jaw]\npivot = [0, 0, -0.1]\nweights = [0, 0.5, 1]\n\0v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n\0\0' \
    > "$c/rig_dir/inline_weights"
# Plates: first byte 0 reads as .exr, 1 as PNG/TIFF/JPEG by content.
for f in "$work"/shoot/plates/cam0/plate.0001.exr; do { printf '\0'; cat "$f"; } > "$c/plate/exr"; done
for f in "$work"/shoot/plates/cam0/plate.0001.png "$repo"/docs/img/rig/jaw_open.png; do
    { printf '\1'; cat "$f"; } > "$c/plate/$(basename "$f")"
done
for f in "$m"/plates/*.* "$m"/plates/support/*.png "$m"/plates/support/*.exr; do
    case "$f" in *.exr) p='\0' ;; *) p='\1' ;; esac
    { printf "$p"; cat "$f"; } > "$c/plate/$(basename "$f")"
done
cp "$work/flow.exr" "$c/flow_exr/"
for f in "$m"/flow/*.exr "$m"/flow/support/*.exr; do cp "$f" "$c/flow_exr/"; done
if [ -f "${FACESOLVE_CACHE:-$HOME/.cache/facesolve}/models/manifest.json" ]; then
    cp "${FACESOLVE_CACHE:-$HOME/.cache/facesolve}/models/manifest.json" "$c/models_manifest/"
fi
echo "seeded $c"
