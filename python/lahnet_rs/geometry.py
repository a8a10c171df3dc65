"""Numpy-facing wrappers of the Rust geometry core: argument checks, dtype and layout
normalisation, then one call into ``_native`` with the GIL released."""

from __future__ import annotations

from typing import Any, Literal, overload

import numpy as np
import numpy.typing as npt

from . import _native
from ._validate import as_points, integer, number, positive_float
from .windows import Windows

#: Partition schemes, the default first (chosen by window compactness, docs/windows.md).
SCHEMES: tuple[str, ...] = tuple(_native.schemes())
DEFAULT_SCHEME: str = _native.DEFAULT_SCHEME

MAX_BINS = 1 << 16
MAX_ROUNDS = 64
MAX_WINDOW_SIZE = 1 << 20  # as the core's windows::MAX_WINDOW_SIZE
MAX_SEED = (1 << 64) - 1


@overload
def voxel_downsample(
    points: Any, voxel_size: float, *, return_index: Literal[False] = ...
) -> npt.NDArray[np.float32]: ...
@overload
def voxel_downsample(
    points: Any, voxel_size: float, *, return_index: Literal[True]
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]: ...
def voxel_downsample(
    points: Any, voxel_size: float, *, return_index: bool = False
) -> npt.NDArray[np.float32] | tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """One point per occupied voxel of side ``voxel_size`` (metres).

    The kept point of a voxel is the first input point that falls in it (as FCGF's
    ``sparse_quantize``), and kept points stay in input order, so the result does not
    depend on the thread count. Voxels are ``floor(p / voxel_size)`` in float64.

    Returns (K, 3) float32 points and, with ``return_index``, the (K,) int64 indices of the
    kept input points.
    """
    pts = as_points(points)
    size = positive_float(voxel_size, "voxel_size")
    kept, index, _coords = _native.voxel_downsample(pts, size)
    return (kept, index) if return_index else kept


def voxelize(points: Any, voxel_size: float) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int64]]:
    """Integer voxel coordinates (K, 3) int32 of the occupied voxels, and the (K,) int64
    index of the input point kept for each (same voxels as :func:`voxel_downsample`)."""
    pts = as_points(points)
    _kept, index, coords = _native.voxel_downsample(pts, positive_float(voxel_size, "voxel_size"))
    return coords, index


def planar_normals(points: Any, k: int = 16, flatness: float = 0.05) -> npt.NDArray[np.float64]:
    """Unit normals (M, 3) float64 of the points whose ``k`` nearest points (themselves
    included) lie on a plane: the principal-component fit's least variance is at most
    ``flatness`` of the total. In point order; a normal's sign is not defined."""
    pts = as_points(points)
    n = integer(k, "k", minimum=1, maximum=len(pts) if len(pts) else 1)
    f = number(flatness, "flatness")
    if not np.isfinite(f) or f < 0:
        raise ValueError(f"flatness must be a finite number >= 0, got {flatness!r}")
    return _native.planar_normals(pts, n, f)


def partition(
    points: Any,
    window_size: int = 128,
    *,
    bins: int = 64,
    rounds: int = 4,
    scheme: str = DEFAULT_SCHEME,
    seed: int = 0,
) -> Windows:
    """Partition points into windows of ``window_size``: hash, sort by hash, cut.

    Schemes (see docs/windows.md for how compact each one's windows are):
      * ``"paper"``: the paper's eqs. 2-3, literally: centred points, Gaussian
        ``S`` of shape (3, rounds, bins/2), cross-polytope ``argmax(cat(PS, -PS))`` per
        round, the mode over rounds (ties: smallest bin), points of a bin ordered along a
        Hilbert curve.
      * ``"hilbert"``: Hilbert order of the bounding cube.
      * ``"lsh-hilbert"``: Hilbert order in a seeded random frame (rotation + shift).
      * ``"morton"``: z-order of the bounding cube.

    Points with equal hashes are ordered by exact coordinates, so the windows are the same
    whatever the input order (up to exact duplicates) and whatever the thread count.
    ``bins``/``rounds`` are used by ``"paper"``, ``seed`` by ``"paper"`` and
    ``"lsh-hilbert"``; all are validated for every scheme.
    """
    pts = as_points(points)
    window_size = integer(window_size, "window_size", minimum=1, maximum=MAX_WINDOW_SIZE)
    bins = integer(bins, "bins", minimum=2, maximum=MAX_BINS)
    if bins % 2:
        raise ValueError(f"bins must be even, got {bins}")
    rounds = integer(rounds, "rounds", minimum=1, maximum=MAX_ROUNDS)
    seed = integer(seed, "seed", minimum=0, maximum=MAX_SEED)
    if not isinstance(scheme, str):
        raise TypeError(f"scheme must be a str, got {type(scheme).__name__}")
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; expected one of {list(SCHEMES)}")
    order, index, hashes = _native.partition(pts, window_size, bins, rounds, scheme, seed)
    return Windows(order=order, index=index, mask=index >= 0, hashes=hashes, scheme=scheme)


def lsh_projections(bins: int = 64, rounds: int = 4, seed: int = 0) -> npt.NDArray[np.float32]:
    """The Gaussian projections ``S`` (3, rounds, bins/2) that ``scheme="paper"`` draws
    (float32: the hash is computed in single precision)."""
    bins = integer(bins, "bins", minimum=2, maximum=MAX_BINS)
    if bins % 2:
        raise ValueError(f"bins must be even, got {bins}")
    rounds = integer(rounds, "rounds", minimum=1, maximum=MAX_ROUNDS)
    return _native.lsh_projections(bins, rounds, integer(seed, "seed", minimum=0, maximum=MAX_SEED))


def random_frame(seed: int = 0) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The rotation (3, 3) and shift (3,) that ``scheme="lsh-hilbert"`` uses for ``seed``."""
    return _native.random_frame(integer(seed, "seed", minimum=0, maximum=MAX_SEED))
