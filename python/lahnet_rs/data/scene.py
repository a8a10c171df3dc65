"""Procedural scenes as lists of primitives for the ray caster (``rust/.../raycast.rs``).

A primitive is a unit cube, capped cylinder or sphere under ``p = R·diag(half)·u + centre``:
tilted boxes, elliptic cylinders and ellipsoids are one primitive each. ``indoor_scene``
builds a furnished room (floor, walls, optional ceiling, cabinets, tables, chairs, shelves,
columns, balls, vases, blobs and tilted clutter at realistic sizes); ``street_scene`` a street
(ground, facades, poles, cars, trees) for the LiDAR scanner.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

CUBE, CYLINDER, SPHERE = 0, 1, 2


def rotation(axis: npt.ArrayLike, angle: float) -> np.ndarray:
    """Rodrigues' rotation about ``axis`` by ``angle`` radians."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def yaw(angle: float) -> np.ndarray:
    return rotation([0, 0, 1], angle)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Scene:
    """Primitives as rows ``[kind, A (3x3 row-major), centre]`` of an (S, 13) array."""

    rows: list[np.ndarray] = field(default_factory=list)
    #: Axis-aligned region where cameras may stand: (lo, hi), each (3,).
    free: tuple[np.ndarray, np.ndarray] | None = None

    def add(
        self, kind: int, half: npt.ArrayLike, centre: npt.ArrayLike, rot: np.ndarray | None = None
    ) -> None:
        a = (np.eye(3) if rot is None else rot) @ np.diag(np.asarray(half, float))
        self.rows.append(np.concatenate([[kind], a.ravel(), np.asarray(centre, float)]))

    def box(self, lo: npt.ArrayLike, hi: npt.ArrayLike, rot: np.ndarray | None = None) -> None:
        """A box given by its (unrotated) corners, rotated about its centre."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self.add(CUBE, (hi - lo) / 2, (hi + lo) / 2, rot)

    def array(self) -> np.ndarray:
        return np.ascontiguousarray(np.stack(self.rows), dtype=np.float64)

    def __len__(self) -> int:
        return len(self.rows)


def _room_shell(s: Scene, w: float, d: float, h: float, ceiling: bool) -> None:
    t = 0.1
    s.box([-t, -t, -t], [w + t, d + t, 0])  # floor
    s.box([-t, -t, 0], [0, d + t, h])
    s.box([w, -t, 0], [w + t, d + t, h])
    s.box([-t, -t, 0], [w + t, 0, h])
    s.box([-t, d, 0], [w + t, d + t, h])
    if ceiling:
        s.box([-t, -t, h], [w + t, d + t, h + t])


def _table(s: Scene, rng: np.random.Generator, xy: np.ndarray, angle: float) -> float:
    """A table (top on four legs) at ``xy``; returns its height."""
    lx, ly = rng.uniform(0.6, 1.6), rng.uniform(0.5, 0.9)
    ht = rng.uniform(0.68, 0.78)
    r = yaw(angle)
    c = np.array([xy[0], xy[1], ht - 0.02])
    s.add(CUBE, [lx / 2, ly / 2, 0.02], c, r)
    round_legs = rng.random() < 0.5
    for sx in (-1, 1):
        for sy in (-1, 1):
            off = r @ np.array([sx * (lx / 2 - 0.06), sy * (ly / 2 - 0.06), 0])
            centre = np.array([xy[0], xy[1], (ht - 0.04) / 2]) + off
            if round_legs:
                s.add(CYLINDER, [0.025, 0.025, (ht - 0.04) / 2], centre)
            else:
                s.add(CUBE, [0.025, 0.025, (ht - 0.04) / 2], centre, r)
    return ht


def _chair(s: Scene, rng: np.random.Generator, xy: np.ndarray, angle: float) -> None:
    r = yaw(angle)
    hs = rng.uniform(0.42, 0.48)
    side = rng.uniform(0.4, 0.5)
    s.add(CUBE, [side / 2, side / 2, 0.025], [xy[0], xy[1], hs], r)
    back = np.array([xy[0], xy[1], hs + 0.25]) + r @ np.array([0, side / 2 - 0.02, 0])
    s.add(CUBE, [side / 2, 0.02, 0.22], back, r @ rotation([1, 0, 0], rng.uniform(-0.2, 0)))
    for sx in (-1, 1):
        for sy in (-1, 1):
            off = r @ np.array([sx * (side / 2 - 0.03), sy * (side / 2 - 0.03), 0])
            s.add(CYLINDER, [0.015, 0.015, hs / 2], np.array([xy[0], xy[1], hs / 2]) + off)


def _shelf(s: Scene, rng: np.random.Generator, xy: np.ndarray, angle: float) -> list[np.ndarray]:
    """A bookshelf; returns the centres of its boards (places for clutter)."""
    r = yaw(angle)
    wd, dp, ht = rng.uniform(0.6, 1.2), rng.uniform(0.25, 0.4), rng.uniform(1.2, 2.0)
    for sx in (-1, 1):
        c = np.array([xy[0], xy[1], ht / 2]) + r @ np.array([sx * wd / 2, 0, 0])
        s.add(CUBE, [0.015, dp / 2, ht / 2], c, r)
    boards = []
    for z in np.linspace(0.05, ht, int(rng.integers(3, 6))):
        c = np.array([xy[0], xy[1], z])
        s.add(CUBE, [wd / 2, dp / 2, 0.012], c, r)
        boards.append(c + np.array([0, 0, 0.012]))
    return boards


def _blob(s: Scene, rng: np.random.Generator, centre: np.ndarray, size: float) -> None:
    """An irregular object: 3-5 overlapping random ellipsoids."""
    for _ in range(int(rng.integers(3, 6))):
        half = rng.uniform(0.3, 0.7, 3) * size
        off = rng.uniform(-0.5, 0.5, 3) * size
        off[2] = abs(off[2])
        s.add(SPHERE, half, centre + off + [0, 0, half[2] * 0.6], random_rotation(rng))


def _clutter(s: Scene, rng: np.random.Generator, base: np.ndarray) -> None:
    """One small object resting near ``base`` (a point on a surface)."""
    kind = rng.integers(0, 5)
    size = rng.uniform(0.05, 0.3)
    if kind == 0:  # tilted box: books, packages
        half = rng.uniform(0.3, 1.0, 3) * size
        s.add(CUBE, half, base + np.array([0, 0, half.min()]), random_rotation(rng))
    elif kind == 1:  # bottle, mug, can (upright or lying)
        rot = np.eye(3) if rng.random() < 0.7 else random_rotation(rng)
        s.add(
            CYLINDER,
            [size * 0.35, size * 0.35, size * 0.6],
            base + np.array([0, 0, size * 0.6]),
            rot,
        )
    elif kind == 2:  # ball, fruit
        s.add(SPHERE, [size * 0.5] * 3, base + np.array([0, 0, size * 0.5]))
    elif kind == 3:  # ellipsoid: cushion, bag
        half = rng.uniform(0.3, 1.0, 3) * size
        s.add(SPHERE, half, base + np.array([0, 0, half[2]]), random_rotation(rng))
    else:
        _blob(s, rng, base, size)


def _wall_items(s: Scene, rng: np.random.Generator, w: float, d: float, h: float) -> None:
    """Flat things on the walls (pictures, boards, radiators, switches, shelves): real
    rooms' walls are rarely bare, and bare walls give no features to learn from."""
    for _ in range(int(rng.integers(6, 16))):
        wall = int(rng.integers(0, 4))
        length = w if wall < 2 else d
        half = np.array([rng.uniform(0.04, 0.6), rng.uniform(0.01, 0.08), rng.uniform(0.04, 0.5)])
        along = rng.uniform(half[0] + 0.05, max(length - half[0] - 0.05, half[0] + 0.06))
        z = rng.uniform(half[2] + 0.05, h - half[2] - 0.05)
        if wall == 0:
            c, r = [along, half[1], z], yaw(0.0)
        elif wall == 1:
            c, r = [along, d - half[1], z], yaw(0.0)
        elif wall == 2:
            c, r = [half[1], along, z], yaw(np.pi / 2)
        else:
            c, r = [w - half[1], along, z], yaw(np.pi / 2)
        if rng.random() < 0.2:  # pipes and cables run along walls
            s.add(CYLINDER, [half[1], half[1], half[0]], c, r @ rotation([0, 1, 0], np.pi / 2))
        else:
            s.add(CUBE, half, c, r)


def indoor_scene(rng: np.random.Generator, *, ceiling: bool | None = None) -> Scene:
    """A furnished, cluttered room: 3.5-7 m x 3-6 m x 2.4-3 m, about 150-350 primitives."""
    w, d, h = rng.uniform(3.5, 7.0), rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0)
    s = Scene()
    _room_shell(s, w, d, h, bool(rng.random() < 0.7) if ceiling is None else ceiling)
    surfaces: list[np.ndarray] = []

    def spot(margin: float) -> np.ndarray:
        return rng.uniform([margin, margin], [w - margin, d - margin])

    for _ in range(int(rng.integers(2, 6))):  # cabinets, sofas, beds against walls
        ext = rng.uniform([0.4, 0.35, 0.4], [2.0, 0.9, 2.1])
        wall = rng.integers(0, 4)
        along = rng.uniform(0.2, (w if wall < 2 else d) - ext[0] - 0.2)
        if wall == 0:
            lo = np.array([along, 0.01, 0])
        elif wall == 1:
            lo = np.array([along, d - ext[1] - 0.01, 0])
        elif wall == 2:
            lo = np.array([0.01, along, 0])
            ext = ext[[1, 0, 2]]
        else:
            lo = np.array([w - ext[1] - 0.01, along, 0])
            ext = ext[[1, 0, 2]]
        s.box(lo, lo + ext, yaw(rng.normal(0, 0.03)))
        surfaces.append(np.array([*(lo[:2] + ext[:2] / 2), ext[2]]))
    for _ in range(int(rng.integers(1, 3))):
        xy = spot(1.0)
        ht = _table(s, rng, xy, rng.uniform(0, np.pi))
        surfaces += [np.array([*(xy + rng.uniform(-0.3, 0.3, 2)), ht]) for _ in range(4)]
        for _ in range(int(rng.integers(0, 4))):
            _chair(s, rng, xy + rng.uniform(-1.0, 1.0, 2), rng.uniform(0, 2 * np.pi))
    for _ in range(int(rng.integers(0, 3))):
        surfaces += _shelf(s, rng, spot(0.4), rng.uniform(0, np.pi))
    for _ in range(int(rng.integers(1, 4))):  # columns, bins, lamps, pipes
        r, hh = rng.uniform(0.05, 0.3), rng.uniform(0.3, h / 2)
        xy = spot(0.4)
        s.add(
            CYLINDER,
            [r, r * rng.uniform(0.7, 1.0), hh],
            [xy[0], xy[1], hh],
            yaw(rng.uniform(0, np.pi)),
        )
    for _ in range(int(rng.integers(2, 6))):  # balls, vases, cushions on the floor
        xy = spot(0.3)
        half = rng.uniform(0.1, 0.35, 3)
        s.add(SPHERE, half, [xy[0], xy[1], half[2]], random_rotation(rng))
    for _ in range(int(rng.integers(1, 4))):
        xy = spot(0.4)
        _blob(s, rng, np.array([xy[0], xy[1], 0.0]), rng.uniform(0.2, 0.5))
    _wall_items(s, rng, w, d, h)
    for _ in range(int(rng.integers(80, 180))):  # clutter on furniture and floor
        if surfaces and rng.random() < 0.7:
            base = surfaces[int(rng.integers(len(surfaces)))] + [*rng.uniform(-0.2, 0.2, 2), 0]
        else:
            base = np.array([*spot(0.2), 0.0])
        _clutter(s, rng, base)
    s.free = (np.array([0.6, 0.6, 1.0]), np.array([w - 0.6, d - 0.6, 1.8]))
    return s


def street_scene(rng: np.random.Generator, length: float = 200.0) -> Scene:
    """A straight street along +x: ground, facades on both sides, poles, cars, trees."""
    s = Scene()
    half_w = rng.uniform(6, 12)  # street half-width to the facades
    s.box([-20, -60, -0.2], [length + 20, 60, 0])
    for side in (-1, 1):
        x = -20.0
        while x < length + 20:
            wd = rng.uniform(8, 30)
            setback = rng.uniform(0, 4)
            depth, ht = rng.uniform(8, 15), rng.uniform(6, 25)
            y0 = side * (half_w + setback)
            lo = [x, min(y0, y0 + side * depth), 0]
            hi = [x + wd, max(y0, y0 + side * depth), ht]
            s.box(lo, hi, yaw(rng.normal(0, 0.02)))
            x += wd + rng.uniform(0, 6)
        for px in np.arange(rng.uniform(0, 20), length, rng.uniform(15, 35)):  # poles
            y = side * (half_w - rng.uniform(0.5, 1.5))
            hh = rng.uniform(2.5, 5)
            s.add(CYLINDER, [0.08, 0.08, hh], [px, y, hh])
        for tx in np.arange(rng.uniform(0, 15), length, rng.uniform(10, 25)):  # trees
            y = side * (half_w - rng.uniform(1.5, 3))
            th, cr = rng.uniform(1.5, 3), rng.uniform(1.2, 3)
            s.add(CYLINDER, [0.15, 0.15, th / 2], [tx, y, th / 2])
            s.add(
                SPHERE,
                [cr, cr, cr * rng.uniform(0.8, 1.3)],
                [tx, y, th + cr * 0.8],
                random_rotation(rng),
            )
        for cx in np.arange(rng.uniform(0, 10), length, rng.uniform(6, 20)):  # parked cars
            if rng.random() < 0.4:
                continue
            y = side * (half_w - rng.uniform(2.5, 3.5))
            r = yaw(rng.normal(0, 0.05) + (0 if rng.random() < 0.5 else np.pi))
            ln, wd = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
            s.add(CUBE, [ln / 2, wd / 2, 0.4], [cx, y, 0.6], r)
            s.add(CUBE, [ln / 4, wd / 2 * 0.9, 0.3], [cx, y, 1.25], r)
    s.free = (np.array([0.0, -1.5, 1.73]), np.array([length, 1.5, 1.73]))
    return s
