#!/usr/bin/env bash
# Builds the Ceres peer harness (needs Debian's libceres-dev) into benchmarks/ceres/build/ and
# runs `facesolve bench solver` with it. Extra arguments go to the bench command.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
if ! dpkg-query -W -f='${Status}' libceres-dev 2>/dev/null | grep -q "install ok installed"; then
    sudo=""
    [[ $(id -u) -eq 0 ]] || sudo=sudo
    $sudo apt-get install -y -qq --no-install-recommends libceres-dev >&2
fi
mkdir -p "$here/build"
g++ -O3 -march=native -DNDEBUG -std=c++17 "$here/ceres_harness.cc" -o "$here/build/ceres_harness" \
    -I/usr/include/eigen3 $(pkg-config --cflags --libs glog 2>/dev/null || echo -lglog) -lceres -lgflags -lpthread
cd "$root"
cargo build --release --bin facesolve
"${CARGO_TARGET_DIR:-target}/release/facesolve" bench solver --ceres "$here/build/ceres_harness" "$@"
