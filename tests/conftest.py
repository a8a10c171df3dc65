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


def _contaminated(real_dir, pair: int, outlier_share: float, seed: int, total: int = 5000):
    """GT correspondences of a real pair (voxels at 2.5 cm whose nearest target voxel under
    the GT is within 2 cm), mixed with random pairs so that ``outlier_share`` of the
    ``total`` correspondences are wrong."""
    rec = lr.read_gt_log(real_dir / "gt_pairs.log")[pair]
    src = lr.voxel_downsample(lr.read_points(real_dir / f"cloud_bin_{rec.source}.ply"), 0.025)
    tgt = lr.voxel_downsample(lr.read_points(real_dir / f"cloud_bin_{rec.target}.ply"), 0.025)
    moved = (src.astype(np.float64) @ rec.matrix[:3, :3].T + rec.matrix[:3, 3]).astype(np.float32)
    d, j = lr.knn(tgt, moved, k=1)
    good = np.flatnonzero(d[:, 0] < 0.02)
    rng = np.random.default_rng(seed)
    n_in = round(total * (1 - outlier_share))
    inl = rng.choice(good, n_in, replace=False)
    inliers = np.stack([inl, j[inl, 0]], axis=1)
    outliers = np.stack(
        [rng.integers(0, len(src), total - n_in), rng.integers(0, len(tgt), total - n_in)], axis=1
    )
    corr = np.concatenate([inliers, outliers])[rng.permutation(total)]
    return src, tgt, corr, rec.matrix


@pytest.fixture(scope="session")
def contaminated(real_dir: Path):
    """``f(pair, outlier_share, seed, total=5000)`` -> (src, tgt, corr, gt) of a real pair."""
    return lambda *a, **kw: _contaminated(real_dir, *a, **kw)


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
