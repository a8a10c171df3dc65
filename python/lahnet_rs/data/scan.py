"""Simulated scanners over :mod:`lahnet_rs.data.scene` primitives (ray casting in Rust).

* :class:`DepthCamera`: a pinhole depth camera (Kinect-like: 640x480, f = 525 px, 0.5-4 m),
  axial noise growing with depth squared (Nguyen et al. 2012), random missing returns.
* :class:`Lidar`: a 64-beam spinning LiDAR (HDL-64E-like: +2° to -24.8° elevation, 0.2°
  azimuth steps, 100 m), range noise and missing returns; returns x, y, z, reflectance.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from .. import _native


def _cast(
    shapes: np.ndarray,
    pose: np.ndarray,
    dirs: np.ndarray,
    t_max: float,
    tiles: npt.NDArray[np.int64] | None = None,
):
    """Hits along ``dirs`` from the pose's origin, in ``dirs``' order. ``tiles`` orders the
    rays for the caster: it culls shapes per block of 64 consecutive rays, so 8 x 8 tiles of
    a sensor's grid (narrow cones) skip more shapes than 64 rays of one row."""
    world = np.ascontiguousarray(dirs @ pose[:3, :3].T, dtype=np.float32)
    origin = np.ascontiguousarray(pose[:3, 3], dtype=np.float64)
    if tiles is None:
        return _native.raycast(shapes, origin, world, 0.0, float(t_max))
    t, sid = _native.raycast(shapes, origin, world[tiles], 0.0, float(t_max))
    out_t, out_id = np.empty_like(t), np.empty_like(sid)
    out_t[tiles], out_id[tiles] = t, sid
    return out_t, out_id


def tile_order(height: int, width: int, tile: int = 8) -> npt.NDArray[np.int64]:
    """Row-major indices of a ``height x width`` grid, tile by tile (``tile x tile``)."""
    idx = np.arange(height * width).reshape(height, width)
    th, tw = -(-height // tile), -(-width // tile)
    pad = np.full((th * tile, tw * tile), -1)
    pad[:height, :width] = idx
    tiles = pad.reshape(th, tile, tw, tile).transpose(0, 2, 1, 3).ravel()
    return tiles[tiles >= 0]


@dataclass(frozen=True)
class DepthCamera:
    """Camera frame: x right, y down, z forward (as 3DMatch's fragments)."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    min_range: float = 0.5
    max_range: float = 4.0
    dropout: float = 0.05
    noise: bool = True
    #: Multiplies the sensor noise: a fragment fused (TSDF) from many frames averages it,
    #: 3DMatch fuses 50; the generator renders a few views and scales by sqrt(views / 50).
    noise_scale: float = 1.0

    @cached_property
    def rays(self) -> npt.NDArray[np.float32]:
        """(H*W, 3) directions with z = 1, so the ray parameter is the depth."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        cx, cy = (self.width - 1) / 2, (self.height - 1) / 2
        d = np.stack([(u - cx) / self.fx, (v - cy) / self.fy, np.ones_like(u, float)], -1)
        return d.reshape(-1, 3).astype(np.float32)

    @cached_property
    def tiles(self) -> npt.NDArray[np.int64]:
        return tile_order(self.height, self.width)

    def scan(
        self, shapes: np.ndarray, pose: np.ndarray, rng: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        """Points (M, 3) float32 in the camera frame seen from ``pose`` (camera to world)."""
        depth, _ = _cast(shapes, pose, self.rays, self.max_range, self.tiles)
        keep = np.isfinite(depth) & (depth >= self.min_range)
        keep &= rng.random(depth.shape) >= self.dropout
        z = depth[keep].astype(np.float64)
        if self.noise:
            sigma = (0.0012 + 0.0019 * (z - 0.4) ** 2) * self.noise_scale
            z = z + rng.normal(size=z.shape) * sigma
        return (self.rays[keep] * z[:, None]).astype(np.float32)


@dataclass(frozen=True)
class Lidar:
    """Sensor frame: x forward, y left, z up (as KITTI's velodyne)."""

    beams: int = 64
    azimuth_steps: int = 1800
    elevation: tuple[float, float] = (2.0, -24.8)
    min_range: float = 0.9
    max_range: float = 100.0
    range_noise: float = 0.02
    dropout: float = 0.05

    @cached_property
    def rays(self) -> npt.NDArray[np.float32]:
        el = np.deg2rad(np.linspace(*self.elevation, self.beams))
        az = np.linspace(0, 2 * np.pi, self.azimuth_steps, endpoint=False)
        e, a = np.meshgrid(el, az, indexing="ij")
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)
        return d.reshape(-1, 3).astype(np.float32)

    @cached_property
    def tiles(self) -> npt.NDArray[np.int64]:
        return tile_order(self.beams, self.azimuth_steps)

    def scan(
        self, shapes: np.ndarray, pose: np.ndarray, rng: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        """(M, 4) float32 x, y, z, reflectance in the sensor frame."""
        t, sid = _cast(shapes, pose, self.rays, self.max_range, self.tiles)
        keep = np.isfinite(t) & (t >= self.min_range)
        keep &= rng.random(t.shape) >= self.dropout
        r = t[keep].astype(np.float64) + rng.normal(size=int(keep.sum())) * self.range_noise
        xyz = self.rays[keep] * r[:, None]
        # A per-surface reflectance with a little speckle.
        refl = (np.sin(sid[keep] * 12.9898) * 0.5 + 0.5) * 0.8 + rng.random(r.shape) * 0.2
        return np.concatenate([xyz, refl[:, None]], axis=1).astype(np.float32)


def look_at(eye: npt.ArrayLike, target: npt.ArrayLike) -> np.ndarray:
    """Camera-to-world pose of a camera (x right, y down, z forward) at ``eye`` looking at
    ``target`` with the world z axis up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose
