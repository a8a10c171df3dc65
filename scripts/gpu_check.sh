#!/usr/bin/env bash
# One prepared check for a machine with a CUDA GPU (nothing in the project depends on one):
# installs the package with its test extras, runs the network / sparse / training tests on
# CUDA (tests/test_cuda.py compares the CUDA torch path with the CPU Rust path), then prints
# bench_features and bench_train on the GPU. Run from the repository root, beside ../shared:
#   bash scripts/gpu_check.sh [OUT_DIR]
set -euo pipefail
out="${1:-results/gpu}"
mkdir -p "$out"
python -m pip install -q ".[test]"
python - <<'PY'
import torch
assert torch.cuda.is_available(), "no CUDA device visible to torch"
print("device:", torch.cuda.get_device_name(0), "torch", torch.__version__)
PY
python -m pytest -q -rs tests/test_cuda.py tests/test_sparse_conv.py tests/test_model.py \
    tests/test_train.py 2>&1 | tee "$out/tests.txt"
python benches/bench_features.py --device cuda --threads "$(nproc)" 2>&1 | tee "$out/bench_features.txt"
python benches/bench_train.py --threads "$(nproc)" 2>&1 | tee "$out/bench_train.txt"
cp -f results/bench_features.json results/bench_train.json "$out/" 2>/dev/null || true
