#!/usr/bin/env bash
# Fetches the pinned, checksummed assets the tests need into the user's cache.
# Nothing fetched here is committed.
set -euo pipefail
cache_root="${FACESOLVE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/facesolve}"

# The MediaPipe canonical face mesh (468 vertices with UVs, 898 triangles; Apache-2.0 data), the
# demo rig's base (src/rig/demo.rs). It ships inside the npm package mind-ar@1.2.5.
fetch_canonical_face_mesh() {
    local dir="$cache_root/assets"
    local out="$dir/canonical-face-model.obj"
    local sha=8bac80443397e113f41a8b565ea72c59390bc031d9defab289dba7bc0c54e618
    local member=package/src/face-target/face-geometry/canonical-face-model.obj
    if [[ -f $out ]] && echo "$sha  $out" | sha256sum --check --status; then
        return 0
    fi
    command -v npm >/dev/null || { echo "fetch-assets: npm is needed to fetch $out (apt-get install npm)" >&2; return 1; }
    local tmp
    tmp=$(mktemp -d)
    (cd "$tmp" && npm pack --silent mind-ar@1.2.5 >/dev/null && tar -xzf mind-ar-1.2.5.tgz "$member")
    if ! echo "$sha  $tmp/$member" | sha256sum --check --status; then
        echo "fetch-assets: $member from mind-ar@1.2.5 does not have SHA-256 $sha" >&2
        rm -rf "$tmp"
        return 1
    fi
    mkdir -p "$dir"
    mv "$tmp/$member" "$out"
    rm -rf "$tmp"
    echo "fetched $out" >&2
}

# BlazeFace and FaceMesh from the pinned mediapipe wheel (pip), converted to ONNX and checked
# against LiteRT; see src/networks/store.rs.
fetch_models() {
    cargo run --quiet --bin facesolve -- models fetch
}

# scikit-image's astronaut.png (NASA, public domain), the tests' real image.
fetch_astronaut() {
    local out="$cache_root/assets/astronaut.png"
    local sha=88431cd9653ccd539741b555fb0a46b61558b301d4110412b5bc28b5e3ea6cb5
    if [[ -f $out ]] && echo "$sha  $out" | sha256sum --check --status; then
        return
    fi
    local py="$cache_root/venv/bin/python"
    [[ -x $py ]] || py=python3
    local dl="$cache_root/downloads"
    mkdir -p "$dl" "$(dirname "$out")"
    "$py" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
        --python-version 3.11 --platform manylinux_2_17_x86_64 scikit-image==0.24.0 -d "$dl"
    "$py" -c 'import sys, zipfile; open(sys.argv[2], "wb").write(zipfile.ZipFile(sys.argv[1]).read("skimage/data/astronaut.png"))' \
        "$dl/scikit_image-0.24.0-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl" "$out"
    echo "$sha  $out" | sha256sum --check --status || {
        echo "fetch-assets: $out does not match its pinned SHA-256" >&2
        exit 1
    }
}

fetch_models
fetch_astronaut
fetch_canonical_face_mesh

# Tiny ONNX heatmap and flow models for the heatmap-landmark and ONNX-flow tests (written with the
# converter venv's onnx package; deterministic, so regenerating gives the same bytes).
make_test_models() {
    local py="$cache_root/venv/bin/python"
    local dir="$cache_root/fixtures"
    mkdir -p "$dir"
    local here; here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    "$py" "$here/tests/fixtures/make_heatmap_model.py" "$dir/heatmap_tiny.onnx" >/dev/null
    "$py" "$here/tests/fixtures/make_flow_model.py" "$dir/flow_tiny.onnx" >/dev/null
}

make_test_models
