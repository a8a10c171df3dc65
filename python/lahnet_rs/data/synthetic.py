"""Procedural indoor geometry, generated offline from a seed.

``synthetic_room`` samples the surfaces of a furnished room (floor, three walls, boxes,
a table, a cylinder) with range-like noise: realistic enough to exercise voxelisation and
window partition at 3DMatch scale without shipping any dataset.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def _rect(rng: np.random.Generator, origin, u, v, n: int) -> np.ndarray:
    """``n`` uniform points on the parallelogram origin + a u + b v, a, b in [0, 1)."""
    a, b = rng.random((2, n, 1))
    return np.asarray(origin) + a * np.asarray(u) + b * np.asarray(v)


def _box(lo, hi) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The five visible faces (no bottom) of an axis-aligned box as (origin, u, v)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    return [
        (np.array([lo[0], lo[1], hi[2]]), dx, dy),  # top
        (lo, dx, dz),
        (lo, dy, dz),
        (lo + dx, dy, dz),
        (lo + dy, dx, dz),
    ]


def _cylinder(rng: np.random.Generator, centre, radius: float, height: float, n: int):
    theta = rng.random(n) * 2 * np.pi
    z = rng.random(n) * height
    x = centre[0] + radius * np.cos(theta)
    y = centre[1] + radius * np.sin(theta)
    return np.stack([x, y, z], axis=1)


def synthetic_room(
    n_points: int = 200_000,
    *,
    seed: int = 0,
    size: tuple[float, float, float] = (5.0, 4.0, 2.6),
    noise: float = 0.003,
) -> npt.NDArray[np.float32]:
    """Points (n_points, 3) float32, metres, on the surfaces of a furnished room."""
    rng = np.random.default_rng(seed)
    w, d, h = size
    faces = [
        (np.zeros(3), np.array([w, 0, 0]), np.array([0, d, 0])),  # floor
        (np.zeros(3), np.array([w, 0, 0]), np.array([0, 0, h])),  # walls
        (np.zeros(3), np.array([0, d, 0]), np.array([0, 0, h])),
        (np.array([w, 0, 0]), np.array([0, d, 0]), np.array([0, 0, h])),
    ]
    for _ in range(rng.integers(3, 7)):
        ext = rng.uniform([0.3, 0.3, 0.4], [1.5, 0.8, 2.0])
        lo = np.append(rng.uniform([0.1, 0.1], [w - ext[0] - 0.1, d - ext[1] - 0.1]), 0.0)
        faces += _box(lo, lo + ext)
    # A table: a thin top on four legs.
    t0 = np.append(rng.uniform([0.5, 0.5], [w - 1.7, d - 1.3]), 0.72)
    faces += _box(t0, t0 + np.array([1.2, 0.8, 0.04]))
    for dx, dy in [(0.05, 0.05), (1.1, 0.05), (0.05, 0.7), (1.1, 0.7)]:
        leg = np.array([t0[0] + dx, t0[1] + dy, 0.0])
        faces += _box(leg, leg + np.array([0.05, 0.05, 0.72]))[1:]
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v in faces])
    cyl_r, cyl_h = 0.25, 1.1
    areas = np.append(areas, 2 * np.pi * cyl_r * cyl_h)
    counts = rng.multinomial(n_points, areas / areas.sum())
    parts = [_rect(rng, o, u, v, c) for (o, u, v), c in zip(faces, counts[:-1], strict=True)]
    centre = rng.uniform([0.5, 0.5], [w - 0.5, d - 0.5])
    parts.append(_cylinder(rng, centre, cyl_r, cyl_h, counts[-1]))
    pts = np.concatenate(parts)
    pts += rng.normal(scale=noise, size=pts.shape)
    return pts[rng.permutation(len(pts))].astype(np.float32)
