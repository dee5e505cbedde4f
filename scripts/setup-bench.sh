#!/usr/bin/env bash
# The trainer benchmark's baselines, in their own project-local venv: PyTorch (the same
# training step) and Sample Factory 2.1.1 with its ViZDoom example (end-to-end frames/s).
# Sample Factory 2.1.1 needs numpy < 2, hence a venv of its own. PyPI's torch is the CUDA
# build (several GB with its nvidia packages); it runs on CPU. Idempotent: a stamp file
# makes a second run instant.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.deps/venv-bench"
stamp="$venv/.d2ah-stamp-1"
[ -f "$stamp" ] && exit 0
echo "setup: benchmark baselines (torch, Sample Factory 2.1.1) into $venv"
[ -x "$venv/bin/pip" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --upgrade pip
"$venv/bin/pip" install -q torch "sample-factory==2.1.1" "numpy<2" "vizdoom==1.3.2" \
  "opencv-python<4.12"
"$venv/bin/python" -c "import torch, numpy, vizdoom, sample_factory, sf_examples.vizdoom.train_vizdoom"
touch "$stamp"
