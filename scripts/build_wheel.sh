#!/usr/bin/env bash
# Builds a portable (manylinux2014, abi3: CPython >= 3.10) wheel into dist/ and checks it.
# The zig linker (ziglang from PyPI) links against an old glibc, so the wheel runs on any
# Linux with glibc >= 2.17 whatever this machine's glibc is.
#   bash scripts/build_wheel.sh            -> dist/lahnet_rs-*-manylinux*.whl
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q "maturin>=1.5,<2" "ziglang>=0.11" "auditwheel>=6"
rm -rf dist
python -m maturin build --release --zig --compatibility manylinux2014 --out dist
python -m auditwheel show dist/*.whl
