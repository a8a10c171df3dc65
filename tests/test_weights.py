"""The bundled default weights: they load, and register the real 3DMatch pairs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import lahnet_rs as lr
from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
from lahnet_rs.metrics import rre, rte
from lahnet_rs.pipeline import WEIGHTS


def test_bundled_weights_load_with_their_card() -> None:
    model = lr.load_model(WEIGHTS / "default")
    assert not model.training and model.config.voxel_size is not None
    size = sum(p.stat().st_size for p in WEIGHTS.glob("default.*"))
    assert size < 40 * 2**20, f"bundled weights are {size / 2**20:.1f} MiB"
    meta = json.loads((WEIGHTS / "default.json").read_text())
    assert meta["config"] == json.loads(json.dumps(model.config.__dict__))
    assert (WEIGHTS / "MODEL_CARD.md").is_file()


def test_default_weights_register_the_real_pairs(real_dir: Path) -> None:
    """RRE < 5 deg and RTE < 10 cm on every real pair (3DMatch test fragments: evaluation
    only, never training)."""
    bench = ThreeDMatchBenchmark(str(real_dir.parent), "3DMatch", missing="skip")
    assert len(bench) == 3
    errors = []
    for p in bench:
        reg = lr.register(p.source, p.target)
        errors.append((p.i, p.j, rre(reg.transform, p.transform), rte(reg.transform, p.transform)))
    bad = [e for e in errors if not (e[2] < 5 and e[3] < 0.1)]
    assert not bad, "pairs (i, j, RRE deg, RTE m) off: " + str(np.round(bad, 3).tolist())
