"""Correspondences: nearest neighbours in feature space, 3D neighbour search, overlap."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from . import _native
from ._validate import as_points, integer, positive_float


def _features(x: Any, name: str) -> npt.NDArray[np.float32]:
    arr = np.asarray(x)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] == 0:
        raise ValueError(f"{name} must have shape (N, D) with D >= 1, got {arr.shape}")
    with np.errstate(over="ignore"):
        return np.ascontiguousarray(arr, dtype=np.float32)


ROTATION_TOLERANCE = 1e-3  # as the core's se3::ROTATION_TOLERANCE


def as_transform(t: Any, name: str = "transform") -> npt.NDArray[np.float64]:
    """A (4, 4) float64 rigid transform: shape, finiteness, last row and rigidity checked."""
    arr = _numeric(t, name)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    if not np.array_equal(arr[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name} must have last row [0, 0, 0, 1], got {arr[3].tolist()}")
    check_rotation(arr[:3, :3], name)
    return np.ascontiguousarray(arr)


def check_rotation(r: npt.NDArray[np.float64], name: str) -> None:
    """Raises unless ``r`` is a rotation: a scale, shear or reflection would make every
    metric and estimate that assumes a rigid motion silently wrong."""
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if not err <= ROTATION_TOLERANCE:
        raise ValueError(
            f"{name} must be rigid: its rotation part is not orthonormal (|R^T R - I| = {err:.2e})"
        )
    if np.linalg.det(r) <= 0:
        raise ValueError(f"{name} must be rigid: its rotation part is a reflection (det < 0)")


def _numeric(t: Any, name: str) -> npt.NDArray[np.float64]:
    arr = np.asarray(t)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _feature_pair(feat_src: Any, feat_tgt: Any) -> tuple[np.ndarray, np.ndarray]:
    a, b = _features(feat_src, "feat_src"), _features(feat_tgt, "feat_tgt")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"feature dimensions differ: {a.shape[1]} vs {b.shape[1]}")
    return a, b


def mutual_matches(feat_src: Any, feat_tgt: Any, *, mutual: bool = True) -> npt.NDArray[np.int64]:
    """(K, 2) int64 pairs ``(i_src, j_tgt)`` of nearest neighbours in feature space.

    Exact: the squared Euclidean distance summed in order in float32, ties to the lowest
    index, i.e. equal to a brute-force loop. With ``mutual`` only pairs that are each
    other's nearest neighbour are kept; otherwise every source row with its nearest target.
    """
    a, b = _feature_pair(feat_src, feat_tgt)
    return _native.mutual_matches(a, b, bool(mutual))


def two_way_matches(feat_src: Any, feat_tgt: Any) -> npt.NDArray[np.int64]:
    """(K, 2) int64 pairs ``(i_src, j_tgt)``: every source row with its nearest target and
    every target row with its nearest source (the same exact search as
    :func:`mutual_matches`), each pair once, sorted. Mutual pairs appear once; the rest are
    the one-way matches of either side, so K lies between max(N, M) and N + M. With
    low-inlier features the second direction adds inliers the first one misses
    (docs/estimation.md, "Two-way matches")."""
    a, b = _feature_pair(feat_src, feat_tgt)
    fwd = _native.mutual_matches(a, b, False)
    bwd = _native.mutual_matches(b, a, False)[:, ::-1]
    return np.unique(np.concatenate([fwd, bwd]), axis=0).astype(np.int64, copy=False)


def top_k_matches(feat_src: Any, feat_tgt: Any, k: int) -> npt.NDArray[np.int64]:
    """(N * min(k, M), 2) int64 pairs ``(i_src, j_tgt)``: the ``k`` nearest target features
    of every source row, row by row, nearest first. The distance and tie order are those of
    :func:`mutual_matches` (exact, lowest index first), so each row's first pair is its
    ``mutual=False`` match. With few sampled points the true match is often a source's
    second or third nearest feature (docs/estimation.md, "Top-k matches")."""
    a, b = _feature_pair(feat_src, feat_tgt)
    k = integer(k, "k", minimum=1, maximum=1 << 16)
    return _native.top_k_matches(a, b, k)


def knn(
    points: Any, queries: Any, k: int = 1
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Distances (Q, k) and indices (Q, k) of the k nearest ``points`` of every query,
    sorted by (distance, index)."""
    pts, qs = as_points(points), as_points(queries, "queries")
    k = integer(k, "k", minimum=1, maximum=1 << 32)
    return _native.knn(pts, qs, k)


def radius_pairs(
    src: Any, tgt: Any, r: float, transform: Any | None = None
) -> npt.NDArray[np.int64]:
    """All (i, j) with ``|T src_i - tgt_j| <= r``, sorted; T defaults to the identity."""
    s, t = as_points(src, "src"), as_points(tgt, "tgt")
    tr = None if transform is None else as_transform(transform)
    return _native.radius_pairs(s, t, positive_float(r, "r"), tr)


def overlap_ratio(src: Any, tgt: Any, transform: Any, r: float) -> float:
    """Share of source points that, moved by ``transform``, have a target point within r."""
    s, t = as_points(src, "src"), as_points(tgt, "tgt")
    return _native.overlap_ratio(s, t, as_transform(transform), positive_float(r, "r"))
