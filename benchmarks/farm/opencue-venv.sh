#!/bin/sh
# A Python venv with OpenCue's pyoutline, for `facesolve farm submit --engine opencue` and the
# outline test in tests/farm.rs (which looks for it at this default place, or at
# $FACESOLVE_PYOUTLINE_PYTHON).
#
#   benchmarks/farm/opencue-venv.sh [DIR]      # default ~/.cache/facesolve-pyoutline-venv
#
# opencue-pyoutline 1.37.0 imports `packaging` without declaring it, so it is installed too.
set -eu
dir=${1:-$HOME/.cache/facesolve-pyoutline-venv}
python3 -m venv "$dir"
"$dir/bin/pip" install --quiet "opencue-pyoutline==1.37.0" "packaging==26.4"
"$dir/bin/python" -c 'import outline, outline.backend.cue, outline.modules.shell; print("pyoutline", outline.__file__)'
echo "FACESOLVE_PYOUTLINE_PYTHON=$dir/bin/python"
