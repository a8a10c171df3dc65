"""Torch datasets of training pairs: voxelisation, random rotation, positive pairs under the
ground truth, and the geometry plan, all in the DataLoader worker."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from ..correspond import radius_pairs
from ..geometry import voxelize
from ..io import read_points
from ..model.plan import GeometryPlan
from .selfsup import ScanCrop, load_crop_pair
from .training import TrainingPair


def random_rotation(rng: np.random.Generator, max_angle: float = np.pi) -> np.ndarray:
    """FCGF's augmentation: axis = rand(3) - 0.5, angle uniform in ±max_angle."""
    axis = rng.random(3) - 0.5
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(-max_angle, max_angle)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


@dataclass
class PairSample:
    """One training pair, voxelised and augmented."""

    source: npt.NDArray[np.float32]  # (N, 3) voxel points, rotated
    target: npt.NDArray[np.float32]
    source_plan: GeometryPlan
    target_plan: GeometryPlan
    positives: npt.NDArray[np.int64]  # (K, 2) (source, target) voxels within the radius
    transform: npt.NDArray[np.float64]  # (4, 4) augmented source -> augmented target


class PairDataset(torch.utils.data.Dataset):
    """Training pairs (labelled, or crops of unlabelled scans) -> :class:`PairSample`.

    ``plan`` builds a geometry plan from voxel coordinates (``model.plan``). Each item's
    augmentation comes from ``(seed, epoch, index)``, so runs repeat exactly whatever the
    worker count; call :meth:`set_epoch` per epoch. With ``aligned`` the source is first
    turned by the ground-truth rotation, so the two random rotations are the pair's only
    relative rotation."""

    def __init__(
        self,
        pairs: Sequence[TrainingPair | ScanCrop],
        plan: Callable[[np.ndarray], GeometryPlan],
        *,
        voxel_size: float = 0.025,
        rotation: float = np.pi,
        positive_radius: float = 1.5,
        seed: int = 0,
        loader: Callable[[object], np.ndarray] = read_points,
        aligned: bool = False,
    ) -> None:
        if not pairs:
            raise ValueError("PairDataset needs at least one pair")
        self.pairs = list(pairs)
        self.plan = plan
        self.voxel_size = float(voxel_size)
        self.rotation = float(rotation)
        self.radius = float(positive_radius) * self.voxel_size
        self.seed, self.epoch = int(seed), 0
        self.loader = loader
        self.aligned = bool(aligned)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.pairs)

    def _prepare(
        self, pts: np.ndarray, rot: np.ndarray, centre: np.ndarray
    ) -> tuple[np.ndarray, GeometryPlan]:
        moved = ((pts - centre) @ rot.T).astype(np.float32)
        coords, index = voxelize(moved, self.voxel_size)
        return moved[index], self.plan(coords)

    def __getitem__(self, k: int) -> PairSample:
        p = self.pairs[k]
        rng = np.random.default_rng([self.seed, self.epoch, k])
        if isinstance(p, ScanCrop):
            src, tgt = load_crop_pair(p, rng)
            gt = np.eye(4)
        else:
            src, tgt = self.loader(p.source), self.loader(p.target)
            gt = p.transform
        r0, r1 = random_rotation(rng, self.rotation), random_rotation(rng, self.rotation)
        if self.aligned:
            r0 = r0 @ gt[:3, :3]
        c0, c1 = src.mean(axis=0), tgt.mean(axis=0)
        a0, a1 = np.eye(4), np.eye(4)  # x' = R (x - c)
        a0[:3, :3], a0[:3, 3] = r0, -r0 @ c0
        a1[:3, :3], a1[:3, 3] = r1, -r1 @ c1
        s, sp = self._prepare(src, r0, c0)
        t, tp = self._prepare(tgt, r1, c1)
        transform = a1 @ gt @ np.linalg.inv(a0)
        pos = radius_pairs(s, t, self.radius, transform)
        return PairSample(s, t, sp, tp, pos, transform)


def collate_pairs(samples: list[PairSample]) -> list[PairSample]:
    """Keeps the samples as a list: the model batches plans itself (``collate_plans``)."""
    return list(samples)
