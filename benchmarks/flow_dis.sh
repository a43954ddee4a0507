#!/usr/bin/env bash
# DIS optical flow per preset (OpenCV 4.6 through the opencv crate) on a synthetic 640x480 pair.
# Usage: benchmarks/flow_dis.sh [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo run --quiet --release --example bench_dis -- "${1:-15}"
