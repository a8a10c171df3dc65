"""Free-space checks for clouds in their sensors' frames.

A scan records surfaces *and* the empty space in front of them: the sensor saw through it.
When each cloud is in its sensor's frame (sensor at the origin: 3DMatch fragments are in the
frame of their first camera, KITTI scans in the LiDAR's), a right alignment puts no point of
one cloud in the space the other sensor saw empty. A wrong alignment of a room's walls and
floor (turned by 90°, or slid along a wall) fills that space. That separates candidates
which the estimators' inlier counts do not (docs/evaluation.md, "Free space").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ._validate import as_points, positive_float

#: Angular size of a range-image cell: 1° is 5 cm at 3 m, the scale of a 5 cm voxel.
DEFAULT_DEGREES = 1.0


def _grid(degrees: float) -> tuple[int, int]:
    """Azimuth columns and elevation rows of the cells (the extra one holds 360° / +90°)."""
    return int(np.ceil(360.0 / degrees)) + 1, int(np.ceil(180.0 / degrees)) + 1


def _cells(points: npt.NDArray[np.float32], degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's range from the origin and its (azimuth, elevation) cell, flattened."""
    p = points.astype(np.float64)
    r = np.linalg.norm(p, axis=1)
    az = np.degrees(np.arctan2(p[:, 0], p[:, 2])) + 180.0  # about y, 0 along +z
    el = np.degrees(np.arctan2(p[:, 1], np.hypot(p[:, 0], p[:, 2]))) + 90.0
    cols, rows = _grid(degrees)
    ia = np.minimum((az / degrees).astype(np.int64), cols - 1)
    ie = np.minimum((el / degrees).astype(np.int64), rows - 1)
    return r, ia * rows + ie


@dataclass(frozen=True)
class RangeImage:
    """The nearest surface in every direction from a cloud's origin: ``ranges[c]`` is the
    smallest range of the cloud's points in cell ``c`` (inf where none fell)."""

    ranges: npt.NDArray[np.float64]
    degrees: float

    @classmethod
    def of(cls, points: npt.ArrayLike, degrees: float = DEFAULT_DEGREES) -> RangeImage:
        """The range image of ``points`` (N, 3), seen from the origin of their frame."""
        pts = _finite(points, "points")
        degrees = positive_float(degrees, "degrees")
        if degrees > 90:
            raise ValueError(f"degrees must be at most 90, got {degrees}")
        cols, rows = _grid(degrees)
        ranges = np.full(cols * rows, np.inf)
        r, c = _cells(pts, degrees)
        np.minimum.at(ranges, c, r)
        return cls(ranges, degrees)

    def in_front(self, points: npt.ArrayLike, margin: float) -> int:
        """How many of ``points`` (in this image's frame) lie in its observed free space:
        more than ``margin`` nearer than the surface seen in their direction."""
        pts = _finite(points, "points")
        margin = positive_float(margin, "margin")
        r, c = _cells(pts, self.degrees)
        seen = self.ranges[c]
        # where nothing was seen (inf) no free space is known
        return int(np.count_nonzero(np.isfinite(seen) & (r < seen - margin)))


def violations(
    source: npt.ArrayLike,
    target: npt.ArrayLike,
    transform: npt.ArrayLike,
    margin: float,
    *,
    images: tuple[RangeImage, RangeImage] | None = None,
    degrees: float = DEFAULT_DEGREES,
) -> int:
    """Points of either cloud that ``transform`` (source -> target, 4x4) puts in the other
    sensor's observed free space, counted both ways. Both clouds must be in their sensors'
    frames. ``images``: the clouds' :class:`RangeImage` (source's, target's), to reuse."""
    src, tgt = _finite(source, "source"), _finite(target, "target")
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"transform must be a finite 4x4 matrix, got shape {t.shape}")
    si, ti = (
        images if images is not None else (RangeImage.of(src, degrees), RangeImage.of(tgt, degrees))
    )
    inv = np.linalg.inv(t)
    into_t = src @ t[:3, :3].T + t[:3, 3]
    into_s = tgt @ inv[:3, :3].T + inv[:3, 3]
    return ti.in_front(into_t, margin) + si.in_front(into_s, margin)


def least_violating(
    source: npt.ArrayLike,
    target: npt.ArrayLike,
    candidates: Sequence[tuple[int, npt.ArrayLike]],
    margin: float,
    share: float,
    *,
    images: tuple[RangeImage, RangeImage] | None = None,
) -> tuple[int | None, int | None]:
    """The free-space rule: of the candidate estimates ``(inliers, transform)`` with at least
    ``share`` of the most inliers (and at least 3), the index of the one whose transform
    puts the fewest points in the other sensor's observed free space (ties: the first) and
    its count; ``(None, None)`` when no candidate has 3 inliers."""
    src, tgt = _finite(source, "source"), _finite(target, "target")
    if images is None:
        images = (RangeImage.of(src), RangeImage.of(tgt))
    most = max((int(n) for n, _ in candidates), default=0)
    best: tuple[int | None, int | None] = (None, None)
    for i, (n, t) in enumerate(candidates):
        if n < share * most or n < 3:
            continue
        v = violations(src, tgt, t, margin, images=images)
        if best[1] is None or v < best[1]:
            best = (i, v)
    return best


def _finite(points: npt.ArrayLike, name: str) -> npt.NDArray[np.float32]:
    pts = as_points(points, name)
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return pts
