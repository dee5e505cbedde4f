#!/usr/bin/env bash
# Creates the project-local venv `.venv-onnx` (onnx, onnxruntime, numpy) that the trainer's
# ONNX checker test runs; does nothing when it is already complete.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -x .venv-onnx/bin/python ] && .venv-onnx/bin/python -c 'import onnx, onnxruntime, numpy' 2>/dev/null; then
    exit 0
fi
python3 -m venv .venv-onnx
.venv-onnx/bin/pip install --quiet --disable-pip-version-check onnx onnxruntime numpy
