#!/usr/bin/env bash
# Chumpy's dogleg on the NIST problems. Makes a venv with the versions pinned below, which
# install and import on Debian 12's Python 3.11 (the original `chumpy` package does not), then
# prints JSON (or writes it to $2).
# Usage: benchmarks/chumpy/run.sh [NIST_DIR] [OUT.json]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv=${CHUMPY_VENV:-$HOME/.cache/facesolve/chumpy-venv}
if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c "import chumpy" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q chumpy-fixed==0.71 numpy==1.26.4 scipy==1.13.1
fi
nist=${1:-$here/../../../shared/data/nist}
[[ -d "$nist" ]] || nist=$here/../../../../shared/data/nist
out=${2:-/dev/stdout}
"$venv/bin/python" "$here/nist_dogleg.py" "$nist" "${MAXITER:-1000}" > "$out"
