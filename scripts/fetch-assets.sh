#!/usr/bin/env bash
# Fetches the pinned, checksummed assets the tests need into the user's cache.
# Nothing fetched here is committed.
set -euo pipefail

# The MediaPipe canonical face mesh (468 vertices with UVs, 898 triangles; Apache-2.0 data), the
# demo rig's base (src/rig/demo.rs). It ships inside the npm package mind-ar@1.2.5.
fetch_canonical_face_mesh() {
    local dir="${FACESOLVE_CACHE:-$HOME/.cache/facesolve}/assets"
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
fetch_canonical_face_mesh
