"""Shared fixtures: synthetic clouds, and the real 3DMatch fragments in ../shared when present."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("LAHNET_SHARED", REPO.parent / "shared"))
REAL = SHARED / "data" / "real" / "3dmatch_7-scenes-redkitchen"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    if not (REAL / "cloud_bin_0.ply").is_file():
        pytest.skip(
            f"real 3DMatch fragments not found at {REAL} (they live in the project's shared/ "
            "folder, not in the repository; set LAHNET_SHARED to point elsewhere)"
        )
    return REAL


@pytest.fixture(scope="session")
def bench_dir() -> Path:
    """The official 3DMatch / 3DLoMatch gt.log, gt.info files of the 8 test scenes."""
    path = SHARED / "data" / "real" / "benchmarks"
    if not (path / "3DMatch").is_dir():
        pytest.skip(f"benchmark ground-truth files not found at {path} (see real_dir)")
    return path


@pytest.fixture(scope="session")
def real_cloud(real_dir: Path) -> np.ndarray:
    """cloud_bin_0 of 7-scenes-redkitchen, full resolution (258k points)."""
    return lr.read_points(real_dir / "cloud_bin_0.ply")


@pytest.fixture(scope="session")
def room() -> np.ndarray:
    return lr.data.synthetic_room(60_000, seed=3)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


#: A very small LAHNet (all parts present) for fast pipeline tests.
TINY_MODEL = dict(
    channels=(8, 16, 32, 64),
    tr_channels=(16, 16, 16, 32),
    conv1_kernel=3,
    gt_windows=(16, 8),
    gt_heads=(2, 2),
    gt_head_dims=(4, 16),
    it_window=4,
    it_heads=2,
    it_head_dim=16,
)


@pytest.fixture(scope="session")
def tiny_model() -> dict:
    return dict(TINY_MODEL)
