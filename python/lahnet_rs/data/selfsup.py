"""Training pairs from unlabelled scans (``lahnet train --self-supervised DIR``).

A scan gives a pair by construction: its points are split at random into two disjoint pools
(so no point is shared), each pool is cropped to a slab along a random horizontal-ish
direction so that the two crops overlap by a fraction drawn from ``overlap``, and each crop
is resampled independently (a randomly offset grid, point dropout, noise along the line of
sight from a virtual sensor). Both crops stay in the scan's frame: the ground truth is the
identity, and the pair dataset then rotates each cloud independently.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..geometry import voxel_downsample
from ..io import read_points

SUFFIXES = (".ply", ".pcd", ".npy", ".npz", ".pth", ".bin")


@dataclass(frozen=True)
class ScanCrop:
    """One unlabelled scan; every draw makes a new crop pair of it."""

    path: Path
    overlap: tuple[float, float] = (0.3, 0.7)


def scan_crops(
    folder: str | os.PathLike[str], *, overlap: tuple[float, float] = (0.3, 0.7)
) -> list[ScanCrop]:
    """Every point file under ``folder`` (recursively) as a :class:`ScanCrop`."""
    lo, hi = overlap
    if not 0 < lo <= hi < 1:
        raise ValueError(
            f"self-supervised overlap band must satisfy 0 < lo <= hi < 1, got {overlap}"
        )
    root = Path(folder)
    files = sorted(p for p in root.rglob("*") if p.suffix.lower() in SUFFIXES and p.is_file())
    if not files:
        raise ValueError(f"no point files ({', '.join(SUFFIXES)}) under {root}")
    return [ScanCrop(p, (float(lo), float(hi))) for p in files]


def _resample(
    pts: np.ndarray, rng: np.random.Generator, grid: float, sensor: np.ndarray
) -> np.ndarray:
    offset = rng.uniform(0, grid, 3).astype(np.float32)
    kept = voxel_downsample(pts + offset, grid) - offset
    kept = kept[rng.random(len(kept)) >= rng.uniform(0.1, 0.3)]
    ray = kept - sensor
    ray /= np.linalg.norm(ray, axis=1, keepdims=True) + 1e-9
    noise = rng.normal(0, rng.uniform(0.002, 0.006), (len(kept), 1))
    return (kept + ray * noise).astype(np.float32)


def crop_pair(
    points: npt.ArrayLike,
    rng: np.random.Generator,
    *,
    overlap: tuple[float, float] = (0.3, 0.7),
    grid: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Two disjoint, independently resampled crops of one scan with overlap in the band
    (as a share of each crop's extent along the cut direction)."""
    pts = np.asarray(points, dtype=np.float32)
    if len(pts) < 100:
        raise ValueError(f"a scan needs at least 100 points to crop, got {len(pts)}")
    pool = rng.random(len(pts)) < 0.5
    theta = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(theta), np.sin(theta), rng.normal(0, 0.2)])
    d /= np.linalg.norm(d)
    s = pts @ d
    q = np.argsort(np.argsort(s)) / len(s)  # rank of each point along d, in [0, 1)
    r = rng.uniform(*overlap)
    a = 1.0 / (2.0 - r)  # each crop spans a; they share r * a
    in_a = q < a
    in_b = q >= 1.0 - a
    centre = pts.mean(axis=0)
    crops = []
    for sel, side in ((in_a & pool, -1), (in_b & ~pool, 1)):
        sensor = centre + side * d * rng.uniform(1.0, 3.0)
        crops.append(_resample(pts[sel], rng, grid, sensor.astype(np.float32)))
    return crops[0], crops[1]


def load_crop_pair(item: ScanCrop, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return crop_pair(read_points(item.path), rng, overlap=item.overlap)
