"""Synthetic benchmarks in the real on-disk layouts, generated offline from a seed.

* :func:`synthetic_room`: points sampled on a furnished room (quick test geometry).
* :func:`synth_indoor`: 3DMatch-like fragments — a procedural room
  (:func:`~lahnet_rs.data.scene.indoor_scene`) scanned by a simulated depth camera, several
  frames fused in the camera frame of the first, 1 cm grid — and pairs in an overlap band,
  written as the 3DMatch benchmark layout (``<out>/<scene>/cloud_bin_<k>.ply`` and
  ``<out>/<benchmark>/<scene>/{gt.log, gt.info, gt_overlap.log}``), so
  ``ThreeDMatchBenchmark(out)`` reads it.
* :func:`synth_outdoor`: a street scanned by a 64-beam LiDAR along a trajectory, written in
  the KITTI odometry layout (``sequences/<seq>/velodyne/*.bin``, ``poses/<seq>.txt``).

Overlap is the 3DMatch/Predator definition: the share of source points (1 cm grid) with a
target point within 3.75 cm under the ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .._validate import integer, positive_float
from ..correspond import overlap_ratio
from ..geometry import voxel_downsample
from ..gtlog import GtRecord, write_gt_info, write_gt_log
from ..io import write_points
from .benchmark_files import information_matrix, write_overlap_log
from .kitti import VELO_TO_CAM
from .scan import DepthCamera, Lidar, look_at
from .scene import indoor_scene, rotation, street_scene

OVERLAP_RADIUS = 0.0375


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


# -- indoor: 3DMatch-like fragments ---------------------------------------------------------


@dataclass(frozen=True)
class Fragment:
    points: npt.NDArray[np.float32]  # in the camera frame of the fragment's first view
    pose: np.ndarray  # (4, 4) camera-to-world of that view


def _view_poses(
    rng: np.random.Generator, free: tuple[np.ndarray, np.ndarray], count: int
) -> list[tuple[np.ndarray, float, float]]:
    """A random walk of (eye, yaw, pitch) through the room's free space."""
    lo, hi = free
    eye = rng.uniform(lo, hi)
    heading = rng.uniform(0, 2 * np.pi)
    out = []
    for _ in range(count):
        out.append((eye.copy(), heading, rng.uniform(-0.6, -0.15)))
        step = rng.uniform(0.2, 0.9)
        move = rng.uniform(0, 2 * np.pi)
        eye = np.clip(
            eye + step * np.array([np.cos(move), np.sin(move), rng.normal(0, 0.1)]), lo, hi
        )
        heading += rng.normal(0, 0.6)
    return out


def _warp(pts: np.ndarray, rng: np.random.Generator, amplitude: float = 0.006) -> np.ndarray:
    """A smooth random displacement field (8 plane waves, wavelengths 8-60 cm, RMS about
    ``amplitude``): TSDF fusion of frames with small pose errors leaves surfaces gently
    warped and never quite planar, and differently in every fragment."""
    waves = 8
    k = rng.normal(size=(waves, 3))
    k *= (2 * np.pi / rng.uniform(0.08, 0.6, waves) / np.linalg.norm(k, axis=1))[:, None]
    dirs = rng.normal(size=(waves, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    amp = amplitude * rng.uniform(0.5, 1.5, waves) * np.sqrt(2 / waves)
    phase = rng.uniform(0, 2 * np.pi, waves)
    return pts + np.sin(pts @ k.T + phase) @ (amp[:, None] * dirs)


def _fragment(
    shapes: np.ndarray,
    view: tuple[np.ndarray, float, float],
    cam: DepthCamera,
    frames: int,
    grid: float,
    rng: np.random.Generator,
) -> Fragment:
    eye, heading, pitch = view
    sweep = np.linspace(-0.25, 0.25, frames) if frames > 1 else np.zeros(1)
    world = []
    first = None
    for k, dyaw in enumerate(sweep):
        a = heading + dyaw
        d = np.array([np.cos(a) * np.cos(pitch), np.sin(a) * np.cos(pitch), np.sin(pitch)])
        e = eye + rng.normal(0, 0.03, 3) if k else eye
        pose = look_at(e, e + d)
        if first is None:
            first = pose
        pts = cam.scan(shapes, pose, rng).astype(np.float64)
        world.append(pts @ pose[:3, :3].T + pose[:3, 3])
    assert first is not None
    pts = np.concatenate(world)
    if cam.noise:
        pts = _warp(pts, rng)
    local = (pts - first[:3, 3]) @ first[:3, :3]  # world -> first camera frame
    local = voxel_downsample(local.astype(np.float32), grid)
    return Fragment(points=local, pose=first)


@dataclass
class SynthReport:
    out: Path
    pairs: int = 0
    fragments: int = 0
    scenes: int = 0
    seconds: float = 0.0
    overlaps: list[float] = field(default_factory=list)

    @property
    def pairs_per_minute(self) -> float:
        return 60.0 * self.pairs / max(self.seconds, 1e-9)


def _to_world(f: Fragment) -> npt.NDArray[np.float32]:
    pose = f.pose
    return (f.points.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)


def _relative(pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """gt.log matrix of (i, j): maps fragment j into fragment i's frame."""
    return np.linalg.inv(pi) @ pj


MIN_BAND = 0.02  # narrowest overlap band accepted
# Fragments smaller than real ones are skipped: the dev-train fragments of 3DMatch's
# redkitchen span 2.5-3.0 m along their longest axis (10th-90th percentile) and hold 3 029
# voxels of 5 cm at least (3 940-6 194); a camera facing a near wall gave 0.6-0.9 m.
MIN_EXTENT = 1.5  # m, longest side of the bounding box
MIN_VOXELS_5CM = 2000
MIN_GRID_POINTS = 2000  # the only size condition before the filter: points at the grid


def _realistic_size(points: np.ndarray) -> bool:
    if len(points) < MIN_GRID_POINTS:
        return False
    extent = float((points.max(0) - points.min(0)).max())
    return extent >= MIN_EXTENT and len(voxel_downsample(points, 0.05)) >= MIN_VOXELS_5CM


MAX_BARREN_SCENES = 12  # scenes in a row without a pair in the band before giving up


def synth_indoor(
    out: str | Path,
    pairs: int,
    *,
    overlap: tuple[float, float] = (0.3, 1.0),
    seed: int = 0,
    grid: float = 0.01,
    fragments_per_scene: int = 8,
    frames_per_fragment: int = 3,
    max_pairs_per_scene: int = 10,
    camera: DepthCamera | None = None,
    benchmark: str = "3DMatch",
    noise: bool = True,
    world_frame: bool = False,
    progress: Callable[[int], None] | None = None,
    realistic_size: bool = True,
) -> SynthReport:
    """Writes ``pairs`` fragment pairs with overlap in ``(lo, hi]`` as a 3DMatch-layout
    benchmark under ``out``. Deterministic for a seed.

    Fragments are in their first camera's frame, as 3DMatch's; ``world_frame=True`` writes
    them in the room's frame instead (every ground truth the identity): pairs that need no
    rotation invariance, for quick learning checks. ``realistic_size=False`` keeps fragments
    smaller than real ones (only 2000 points at the grid are required), as the generator did
    before the size filter."""
    lo, hi = (float(v) for v in overlap)
    if not 0 <= lo < hi <= 1:
        raise ValueError(f"overlap band must satisfy 0 <= lo < hi <= 1, got {overlap}")
    if hi - lo < MIN_BAND:
        raise ValueError(
            f"overlap band {lo}-{hi} is narrower than {MIN_BAND}: almost no pair falls in it"
        )
    integer(pairs, "pairs", minimum=1, maximum=1_000_000)
    integer(fragments_per_scene, "fragments_per_scene", minimum=2, maximum=64)
    integer(frames_per_fragment, "frames_per_fragment", minimum=1, maximum=64)
    integer(max_pairs_per_scene, "max_pairs_per_scene", minimum=1)
    positive_float(grid, "grid")
    # Fused Kinect fragments stay rough: 3DMatch's flattest surfaces scatter by 3-4 mm at
    # 6 cm (fusion averages the white noise, but depth bias and pose drift remain), so the
    # per-frame noise is kept at 3/4 of the sensor model rather than averaged away.
    cam = camera or DepthCamera(noise=noise, noise_scale=0.75)
    out = Path(out)
    report = SynthReport(out=out)
    t0 = time.perf_counter()
    scene_idx = 0
    barren = 0  # scenes in a row without a pair in the band
    while report.pairs < pairs:
        if barren >= MAX_BARREN_SCENES:
            raise ValueError(
                f"no fragment pair with overlap in ({lo}, {hi}] in {barren} scenes in a row: "
                "the band is not reachable with these settings"
            )
        rng = np.random.default_rng([seed, scene_idx])
        scene_idx += 1
        scene = indoor_scene(rng)
        shapes = scene.array()
        assert scene.free is not None
        views = _view_poses(rng, scene.free, fragments_per_scene)
        frags = [_fragment(shapes, v, cam, frames_per_fragment, grid, rng) for v in views]
        found = []
        sized = [
            _realistic_size(f.points) if realistic_size else len(f.points) >= MIN_GRID_POINTS
            for f in frags
        ]
        for i in range(len(frags)):
            for j in range(i + 1, len(frags)):
                if not (sized[i] and sized[j]):
                    continue
                t = _relative(frags[i].pose, frags[j].pose)
                ov = overlap_ratio(frags[j].points, frags[i].points, t, OVERLAP_RADIUS)
                if lo < ov <= hi:
                    found.append((i, j, ov, t))
        rng.shuffle(found)
        found = sorted(found[: min(max_pairs_per_scene, pairs - report.pairs)])
        barren = 0 if found else barren + 1
        if not found:
            continue
        name = f"synth-{seed}-{scene_idx - 1:04d}"
        if world_frame:
            frags = [Fragment(_to_world(f), np.eye(4)) for f in frags]
            found = [(i, j, ov, np.eye(4)) for i, j, ov, _ in found]
        _write_scene(out, benchmark, name, frags, found, rng)
        report.scenes += 1
        report.fragments += len({k for i, j, *_ in found for k in (i, j)})
        report.pairs += len(found)
        report.overlaps += [ov for _, _, ov, _ in found]
        if progress is not None:
            progress(len(found))
    report.seconds = time.perf_counter() - t0
    return report


def _write_scene(
    out: Path,
    benchmark: str,
    name: str,
    frags: list[Fragment],
    found: list,
    rng: np.random.Generator,
) -> None:
    frag_dir = out / name
    gt_dir = out / benchmark / name
    frag_dir.mkdir(parents=True, exist_ok=True)
    gt_dir.mkdir(parents=True, exist_ok=True)
    for k in sorted({k for i, j, *_ in found for k in (i, j)}):
        write_points(frag_dir / f"cloud_bin_{k}.ply", frags[k].points)
    n = len(frags)
    logs, infos, overlaps = [], [], []
    for i, j, ov, t in found:
        src = frags[j].points.astype(np.float64) @ t[:3, :3].T + t[:3, 3]
        info = information_matrix(src.astype(np.float32), frags[i].points, rng)
        logs.append(GtRecord(i, j, n, t))
        infos.append(GtRecord(i, j, n, info))
        overlaps.append((i, j, ov))
    write_gt_log(gt_dir / "gt.log", logs)
    write_gt_info(gt_dir / "gt.info", infos)
    write_overlap_log(gt_dir / "gt_overlap.log", overlaps)


# -- outdoor: KITTI-like sequences --------------------------------------------------------


def synth_outdoor(
    out: str | Path,
    *,
    sequence: str = "00",
    scans: int = 60,
    step: float = 1.0,
    seed: int = 0,
    lidar: Lidar | None = None,
) -> Path:
    """Writes a KITTI odometry sequence: ``scans`` LiDAR scans ``step`` metres apart along a
    street, ``sequences/<seq>/velodyne/%06d.bin`` and ``poses/<seq>.txt`` (camera-0 poses,
    T_world<-cam0, 12 values per line, with FCGF's fixed velodyne-to-camera matrix)."""
    integer(scans, "scans", minimum=1, maximum=100_000)
    positive_float(step, "step")
    if not (isinstance(sequence, str) and sequence.isalnum()):
        raise ValueError(f"sequence must be a short alphanumeric name, got {sequence!r}")
    rng = np.random.default_rng([seed, 1])
    length = scans * step + 40
    scene = street_scene(rng, length)
    shapes = scene.array()
    sensor = lidar or Lidar()
    out = Path(out)
    velo = out / "sequences" / sequence / "velodyne"
    velo.mkdir(parents=True, exist_ok=True)
    (out / "poses").mkdir(parents=True, exist_ok=True)
    lines = []
    y, heading = 0.0, 0.0
    for k in range(scans):
        pose_velo = np.eye(4)
        pose_velo[:3, :3] = rotation([0, 0, 1], heading)
        pose_velo[:3, 3] = [10.0 + k * step, y, 1.73]
        scan = sensor.scan(shapes, pose_velo, rng)
        scan.astype("<f4").tofile(velo / f"{k:06d}.bin")
        # KITTI poses are camera-0 poses: T_world<-cam = T_world<-velo · T_velo<-cam.
        pose_cam = pose_velo @ np.linalg.inv(VELO_TO_CAM)
        lines.append(" ".join(f"{v:.9e}" for v in pose_cam[:3].ravel()))
        y = float(np.clip(y + rng.normal(0, 0.05), -1.0, 1.0))
        heading = float(np.clip(heading + rng.normal(0, 0.01), -0.05, 0.05))
    (out / "poses" / f"{sequence}.txt").write_text("\n".join(lines) + "\n")
    return out
