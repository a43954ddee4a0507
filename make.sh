#!/usr/bin/env bash
# One entry point for a fresh machine: installs what is missing, then calls cargo.
#   ./make.sh demo   run the main job on the embedded default
#   ./make.sh test   run the whole test suite
set -euo pipefail
cd "$(dirname "$0")"
# Outside the clone, so a fresh clone on the same machine rebuilds incrementally.
export PATH="$HOME/.cargo/bin:$PATH"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/facesolve/target}"

scripts/install-system-deps.sh

case "${1:-}" in
demo)
    shift
    scripts/fetch-assets.sh
    # The demo runs `facesolve synth`, which is the facesolve-synth binary beside facesolve.
    cargo build --quiet --workspace --bins
    "$CARGO_TARGET_DIR/debug/facesolve" demo "$@"
    ;;
test)
    shift
    scripts/fetch-assets.sh
    cargo test --workspace "$@"
    ;;
*)
    echo "usage: ./make.sh demo|test" >&2
    exit 2
    ;;
esac
