#!/usr/bin/env bash
# Installs, with apt-get, the Debian packages the build and tests need, if any are missing:
# OpenCV and clang for the opencv crate's bindings, mrcal (the calibration peer and fixtures),
# ImageMagick (an independent EXR/PNG reader in the tests), python3-venv for the model
# converter's venv, and npm, which scripts/fetch-assets.sh uses to fetch the canonical face mesh.
set -euo pipefail
# chromium: tests/report_browser.rs opens the HTML reports in it, headless.
packages=(libopencv-dev clang libclang-dev pkg-config python3-mrcal libmrcal-dev imagemagick libmagickcore-6.q16-6-extra python3-venv chromium)
# Debian's npm only when no npm is on the PATH: a Node.js from elsewhere (e.g. NodeSource's
# nodejs, which bundles npm) conflicts with Debian's npm package.
command -v npm >/dev/null || packages+=(npm)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "installing: ${missing[*]}" >&2
    sudo=""
    [[ $(id -u) -eq 0 ]] || sudo=sudo
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi
