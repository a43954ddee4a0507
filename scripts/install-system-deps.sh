#!/usr/bin/env bash
# Installs, with apt-get, the Debian packages the build and tests need, if any are missing.
set -euo pipefail
# chromium: tests/report_browser.rs opens the HTML reports in it, headless.
packages=(libopencv-dev clang libclang-dev pkg-config python3-mrcal libmrcal-dev imagemagick libmagickcore-6.q16-6-extra chromium)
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
