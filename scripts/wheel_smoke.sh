#!/usr/bin/env bash
# Installs the wheel from dist/ into a fresh virtual environment and uses it with no Rust
# toolchain on PATH, from outside the repository: import, partition, RANSAC, and `register`
# of a generated pair with the bundled weights, which must not import torch (an optional
# dependency). The venv sees this machine's site-packages (--system-site-packages) only so
# that the dependencies are not downloaded again; the test asserts that lahnet_rs itself is
# imported from the venv's copy of the wheel.
#   bash scripts/wheel_smoke.sh
set -euo pipefail
cd "$(dirname "$0")/.."
wheel=$(ls dist/lahnet_rs-*manylinux*.whl)
venv=$(mktemp -d)/venv
python3 -m venv --system-site-packages "$venv"
"$venv/bin/python" -m pip install -q --force-reinstall --no-deps "$wheel"
"$venv/bin/python" -m pip check >/dev/null || true
work=$(mktemp -d)
cd "$work"
PATH="$venv/bin:/usr/bin:/bin" CARGO_HOME=/nonexistent RUSTUP_HOME=/nonexistent \
  "$venv/bin/python" - "$venv" <<'PY'
import shutil, sys
import numpy as np
venv = sys.argv[1]
assert shutil.which("cargo") is None and shutil.which("rustc") is None, "Rust on PATH"
import lahnet_rs as lr
assert lr.__file__.startswith(venv), f"not the wheel's copy: {lr.__file__}"
assert "torch" not in sys.modules
room = lr.data.synthetic_room(40_000, seed=3)
w = lr.partition(room, 64)
assert sorted(w.order.tolist()) == list(range(len(room)))
c = np.stack([np.arange(2000)] * 2, 1)
res = lr.ransac(room[:2000], room[:2000] + 0.1, c, distance=0.02)
assert res.success and abs(res.transform[0, 3] - 0.1) < 1e-3
t = np.eye(4)
a = np.radians(20)
t[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
t[:3, 3] = [0.2, -0.1, 0.05]
reg = lr.register(room, room @ t[:3, :3].T + t[:3, 3], seed=0)
err = lr.metrics.rre(reg.transform, t), lr.metrics.rte(reg.transform, t)
print(f"wheel smoke: register RRE {err[0]:.2f} deg, RTE {err[1]:.3f} m, reliable {reg.reliable}")
assert err[0] < 5 and err[1] < 0.1
assert "torch" not in sys.modules, "register imported torch"
PY
PATH="$venv/bin:/usr/bin:/bin" "$venv/bin/lahnet" --help >/dev/null
# the documentation ships in the wheel, figures included
PATH="$venv/bin:/usr/bin:/bin" "$venv/bin/lahnet" docs evaluation | grep -q "^# Registration"
test -f "$(dirname "$(PATH="$venv/bin:/usr/bin:/bin" "$venv/bin/lahnet" docs evaluation --path)")/overlay.png"
echo "wheel smoke test passed: $(basename "$wheel")"
