#!/usr/bin/env bash
# Project-local Python tools the tests use: the PyPI ViZDoom wheel (an outside bot and
# the engine benchmark's baseline), onnx's checker and onnxruntime (export checks).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.deps/venv-py"
stamp="$venv/.d2ah-stamp-1"
[ -f "$stamp" ] && exit 0
echo "setup: Python tools into $venv"
[ -x "$venv/bin/pip" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --upgrade pip
"$venv/bin/pip" install -q "vizdoom==1.3.2" "onnx==1.17.0" "onnxruntime==1.20.1" "numpy<2.3"
touch "$stamp"
