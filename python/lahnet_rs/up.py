"""A cloud's up direction from its horizontal surfaces, to level it before a yaw search.

Indoors, floors, counters and table tops are horizontal, so the normals of planar patches
pile up along gravity. A mean shift of the (sign-folded) normals that starts at the frame's
nominal up axis and narrows its window converges to that pile. A handheld camera is only
roughly upright: on the redkitchen dev-train 3DMatch pairs the camera's y axes of two
fragments disagree by 14.4° (median; 28.3° at the 90th percentile) once the ground truth
aligns them, while the estimated up directions agree to 1.1° (2.3°; at most 3.8°)
(docs/evaluation.md, "Levelling"). A camera pitched more than about 45° from level is out
of the first window's reach: the mean shift then settles on a wall."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._validate import as_points, integer, positive_float

#: Neighbours of a normal's plane fit, and the largest share of the variance off the
#: plane for a patch to count as planar.
NEIGHBOURS = 16
FLATNESS = 0.05
#: Mean-shift windows (degrees): wide enough at first to reach gravity from a camera
#: pitched by 45°, then narrow so that walls' and slopes' normals drop out.
WINDOWS_DEG = (45.0, 30.0, 20.0, 12.0, 8.0, 8.0, 8.0)
#: Below this many planar normals within the last window the estimate is not trusted and
#: the nominal axis is returned.
MIN_SUPPORT = 30


@dataclass(frozen=True)
class Up:
    """The up direction (unit, in the hemisphere of the nominal axis), the planar normals
    that support it and whether it was estimated (False: the nominal axis, too little
    support); ``normals``: every planar normal found (the walls' give the yaw prior,
    :mod:`lahnet_rs.yaw`)."""

    direction: np.ndarray
    support: int
    estimated: bool
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)


def _normals(p: np.ndarray) -> np.ndarray:
    """Unit normals of the planar neighbourhoods of ``p`` (PCA of ``NEIGHBOURS`` points)."""
    from .geometry import planar_normals

    return planar_normals(p, min(NEIGHBOURS, len(p)), FLATNESS)


def estimate_up(points: object, voxel_size: float, axis: int = 1) -> Up:
    """The up direction of ``points`` (N, 3): the mean shift of planar normals from the
    coordinate ``axis`` (1: y, a camera's; 2: z, a LiDAR's), on a ``voxel_size`` grid."""
    from .geometry import voxel_downsample

    p = as_points(points, "points")
    v = positive_float(voxel_size, "voxel_size")
    e = np.eye(3)[integer(axis, "up_axis", minimum=0, maximum=2)]
    p = voxel_downsample(p, v)
    if len(p) < NEIGHBOURS:
        return Up(e, 0, False)
    n = _normals(p)
    a, support = e, 0
    for deg in WINDOWS_DEG:
        s = n @ a
        near = np.abs(s) >= np.cos(np.radians(deg))
        support = int(near.sum())
        if support < MIN_SUPPORT:
            return Up(e, support, False, n)
        m = (n[near] * np.sign(s[near])[:, None]).sum(0)
        a = m / np.linalg.norm(m)
    return Up(a, support, True, n)


def leveling(up: np.ndarray, axis: int = 1) -> np.ndarray:
    """The smallest rotation (3, 3) that turns unit ``up`` onto coordinate ``axis``."""
    e = np.eye(3)[axis]
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    c = float(u @ e)
    k = np.cross(u, e)
    s = float(np.linalg.norm(k))
    if s < 1e-12:  # parallel, or opposite: half a turn about an axis normal to e
        if c > 0:
            return np.eye(3)
        k = np.eye(3)[(axis + 1) % 3]
        return 2 * np.outer(k, k) - np.eye(3)
    k /= s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx
