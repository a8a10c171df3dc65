"""KITTI odometry (reference/protocols.md §2): the layout ``<root>/sequences/<seq>/velodyne/
<t>.bin`` + ``<root>/poses/<seq>.txt``, FCGF's pair selection (≥ 10 m apart), FCGF's fixed
velodyne-to-camera matrix, and ground truth refined by point-to-point ICP (small_gicp),
cached under ``<root>/icp``.

Pairs are (source = scan t0, target = scan t1, t1 > t0); ``transform`` maps source to target.
``composition="fcgf"`` reproduces FCGF's cached ground truth ``M @ T_icp`` (ICP run on
``M·x0``; the mathematically consistent order would be ``T_icp @ M``, ``"exact"``), so numbers
stay comparable with published ones.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..geometry import voxel_downsample
from ..io import read_kitti_bin

PathLike = str | os.PathLike[str]

#: FCGF's hard-coded velodyne-to-camera transform (cam <- velo), used for every sequence.
VELO_TO_CAM = np.array(
    [
        [7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
        [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
        [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
#: FCGF removes this pair (sequence 8, scans 15 and 58).
EXCLUDED = {(8, 15, 58)}
TEST_SEQUENCES = (8, 9, 10)


def read_poses(path: PathLike) -> npt.NDArray[np.float64]:
    """``poses/<seq>.txt``: one 3x4 row-major camera-0 pose (T_world<-cam0) per line."""
    path = Path(path)
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    try:
        vals = np.array(rows, dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: poses must be lines of 12 numbers") from None
    if vals.ndim != 2 or vals.shape[1] != 12:
        raise ValueError(f"{path}: poses must be lines of 12 numbers, got shape {vals.shape}")
    out = np.tile(np.eye(4), (len(vals), 1, 1))
    out[:, :3, :] = vals.reshape(-1, 3, 4)
    return out


def select_pairs(
    poses: npt.NDArray[np.float64],
    scans: Sequence[int],
    *,
    min_dist: float = 10.0,
    horizon: int = 100,
) -> list[tuple[int, int]]:
    """FCGF's KITTINMPairDataset selection: from the current scan, the first scan within
    ``horizon`` whose camera centre is more than ``min_dist`` away, minus one; then continue
    after it. Where that scan is missing (FCGF's loop would never end), move on one scan."""
    have = set(int(s) for s in scans)
    centres = poses[:, :3, 3]
    out = []
    cur = min(have) if have else 0
    while cur in have:
        ahead = centres[cur : cur + horizon]
        far = np.flatnonzero(np.linalg.norm(ahead - centres[cur], axis=1) > min_dist)
        if len(far) == 0:
            cur += 1
            continue
        nxt = cur + int(far[0]) - 1
        if nxt in have:
            out.append((cur, nxt))
            cur = nxt + 1
        else:
            cur += 1
    return out


def odometry_transform(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """FCGF's ``M = A⁻¹ P1⁻¹ P0 A`` (A = velo-to-cam): scan t0 into scan t1's frame."""
    a = VELO_TO_CAM
    return np.linalg.inv(a) @ np.linalg.inv(p1) @ p0 @ a


def refine_icp(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray,
    *,
    composition: str = "fcgf",
    voxel: float = 0.05,
    threshold: float = 0.2,
    iterations: int = 200,
    threads: int = 1,
) -> np.ndarray:
    """Point-to-point ICP (small_gicp) from ``init``, FCGF's settings: 5 cm voxels, 0.2 m,
    200 iterations. ``"fcgf"`` returns ``init @ T_icp`` with ICP run on ``init·source``,
    ``"exact"`` the ICP result started at ``init`` on the raw source."""
    try:
        import small_gicp
    except ImportError:
        raise ValueError("ICP refinement needs small_gicp: pip install small_gicp") from None
    if composition not in ("fcgf", "exact"):
        raise ValueError(f"composition must be 'fcgf' or 'exact', got {composition!r}")
    src = voxel_downsample(source, voxel).astype(np.float64)
    tgt = voxel_downsample(target, voxel).astype(np.float64)
    kw = dict(
        registration_type="ICP",
        downsampling_resolution=voxel,
        max_correspondence_distance=threshold,
        max_iterations=iterations,
        num_threads=threads,
    )
    if composition == "exact":
        return np.asarray(small_gicp.align(tgt, src, init, **kw).T_target_source)
    moved = src @ init[:3, :3].T + init[:3, 3]
    t_icp = np.asarray(small_gicp.align(tgt, moved, np.eye(4), **kw).T_target_source)
    return init @ t_icp


@dataclass(frozen=True)
class KittiPair:
    sequence: int
    t0: int
    t1: int
    transform: npt.NDArray[np.float64]  # source (t0) -> target (t1)
    source: npt.NDArray[np.float32] | None = None
    target: npt.NDArray[np.float32] | None = None


def _seq_name(root: Path, seq: int) -> str:
    for name in (f"{seq:02d}", str(seq)):
        if (root / "sequences" / name).is_dir():
            return name
    raise ValueError(f"sequence {seq} not found under {root / 'sequences'}")


class KITTIOdometry(Sequence[KittiPair]):
    """The FCGF pairs of some sequences, ground truth refined by ICP (cached)."""

    def __init__(
        self,
        root: PathLike,
        sequences: Sequence[int] = TEST_SEQUENCES,
        *,
        min_dist: float = 10.0,
        icp: bool = True,
        composition: str = "fcgf",
        cache: bool = True,
        threads: int = 1,
    ) -> None:
        self.root = Path(root)
        self.icp, self.composition, self.cache, self.threads = icp, composition, cache, threads
        if composition not in ("fcgf", "exact"):
            raise ValueError(f"composition must be 'fcgf' or 'exact', got {composition!r}")
        self.pairs: list[tuple[int, int, int]] = []
        self._poses: dict[int, np.ndarray] = {}
        for seq in sequences:
            name = _seq_name(self.root, seq)
            poses = read_poses(self.root / "poses" / f"{name}.txt")
            scans = sorted(
                int(p.stem) for p in (self.root / "sequences" / name / "velodyne").glob("*.bin")
            )
            if len(poses) < (max(scans) + 1 if scans else 0):
                raise ValueError(f"poses/{name}.txt has {len(poses)} poses for {len(scans)} scans")
            self._poses[seq] = poses
            for t0, t1 in select_pairs(poses, scans, min_dist=min_dist):
                if (seq, t0, t1) not in EXCLUDED:
                    self.pairs.append((seq, t0, t1))

    def scan(self, seq: int, t: int) -> npt.NDArray[np.float32]:
        name = _seq_name(self.root, seq)
        return read_kitti_bin(self.root / "sequences" / name / "velodyne" / f"{t:06d}.bin")

    def ground_truth(self, seq: int, t0: int, t1: int, x0=None, x1=None) -> np.ndarray:
        poses = self._poses[seq]
        m = odometry_transform(poses[t0], poses[t1])
        if not self.icp:
            return m
        sub = "icp" if self.composition == "fcgf" else "icp-exact"
        path = self.root / sub / f"{seq}_{t0}_{t1}.npy"
        if self.cache and path.is_file():
            return np.load(path, allow_pickle=False)
        x0 = self.scan(seq, t0) if x0 is None else x0
        x1 = self.scan(seq, t1) if x1 is None else x1
        t = refine_icp(x0, x1, m, composition=self.composition, threads=self.threads)
        if self.cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, t)
            os.replace(tmp, path)  # atomic: parallel workers never read half a file
        return t

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int) -> KittiPair:  # type: ignore[override]
        seq, t0, t1 = self.pairs[k]
        x0, x1 = self.scan(seq, t0), self.scan(seq, t1)
        return KittiPair(seq, t0, t1, self.ground_truth(seq, t0, t1, x0, x1), x0, x1)

    def __iter__(self) -> Iterator[KittiPair]:
        for k in range(len(self)):
            yield self[k]


def write_pair_list(path: PathLike, pairs: Sequence[KittiPair]) -> None:
    """Refined pairs as text: ``seq t0 t1`` and the 16 entries of the source->target matrix."""
    with open(path, "w") as f:
        for p in pairs:
            vals = " ".join(f"{v:.10e}" for v in np.asarray(p.transform).ravel())
            f.write(f"{p.sequence} {p.t0} {p.t1} {vals}\n")


def read_pair_list(path: PathLike) -> list[KittiPair]:
    """Already-refined pairs: our text format (:func:`write_pair_list`) or GeoTransformer's
    ``metadata/{train,val,test}.pkl`` (frame0 = later scan = target, ``transform`` maps
    frame1 to frame0)."""
    path = Path(path)
    if path.suffix == ".pkl":
        from .safe_pickle import load

        out = []
        for d in load(path):
            t = np.asarray(d["transform"], dtype=np.float64)
            seq, f0, f1 = int(d["seq_id"]), int(d["frame0"]), int(d["frame1"])
            src, tgt = (f1, f0) if f1 < f0 else (f0, f1)
            out.append(KittiPair(seq, src, tgt, t))
        return out
    out = []
    for k, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        v = line.split()
        if len(v) != 19:
            raise ValueError(f"{path}:{k + 1}: expected 19 values, got {len(v)}")
        out.append(
            KittiPair(
                int(v[0]), int(v[1]), int(v[2]), np.array(v[3:], dtype=np.float64).reshape(4, 4)
            )
        )
    return out
