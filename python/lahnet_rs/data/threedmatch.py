"""The 3DMatch / 3DLoMatch benchmark layout (reference/protocols.md §1).

Fragments: ``<data_root>/<scene>/cloud_bin_<i>.{ply,pth,npz,npy,pcd}`` (a scene folder may
also be named ``<prefix>_<scene>``). Ground truth:
``<benchmarks_dir>/<3DMatch|3DLoMatch>/<scene>/{gt.log, gt.info, gt_overlap.log}``; with
``benchmarks_dir=None`` it is looked for in ``data_root`` and ``data_root/benchmarks`` (so a
folder written by ``lahnet synth`` reads as ``ThreeDMatchBenchmark(out)``).

Convention, converted once here: a gt.log record ``i j`` maps fragment j into fragment i,
so ``source = cloud_bin_j``, ``target = cloud_bin_i``, ``transform`` maps source to target.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..gtlog import read_gt_info, read_gt_log
from ..io import read_points
from .benchmark_files import read_overlap_log

PathLike = str | os.PathLike[str]
SUFFIXES = (".ply", ".pth", ".npz", ".npy", ".pcd")
BENCHMARKS = ("3DMatch", "3DLoMatch")


@dataclass(frozen=True)
class PairInfo:
    """A benchmark pair without its points."""

    scene: str
    i: int  # target fragment (gt.log first id)
    j: int  # source fragment
    n: int  # fragments in the scene
    transform: npt.NDArray[np.float64]  # (4, 4) source -> target
    info: npt.NDArray[np.float64] | None  # (6, 6) gt.info matrix
    overlap: float | None  # gt_overlap.log value
    source_path: Path | None
    target_path: Path | None

    @property
    def consecutive(self) -> bool:
        """Consecutive fragments are left out of registration recall (j - i <= 1)."""
        return self.j - self.i <= 1


@dataclass(frozen=True)
class Pair(PairInfo):
    source: npt.NDArray[np.float32] = None  # type: ignore[assignment]
    target: npt.NDArray[np.float32] = None  # type: ignore[assignment]


def _find_gt_root(data_root: Path, benchmark: str, benchmarks_dir: PathLike | None) -> Path:
    candidates = [Path(benchmarks_dir)] if benchmarks_dir else [data_root, data_root / "benchmarks"]
    for c in candidates:
        if (c / benchmark).is_dir():
            return c / benchmark
    where = ", ".join(str(c / benchmark) for c in candidates)
    raise ValueError(f"no {benchmark} ground truth found (looked in {where})")


def _scene_dir(data_root: Path, scene: str) -> Path | None:
    direct = data_root / scene
    if direct.is_dir():
        return direct
    for d in sorted(data_root.glob(f"*_{scene}")):
        if d.is_dir():
            return d
    return None


def _fragment(scene_dir: Path | None, k: int) -> Path | None:
    if scene_dir is None:
        return None
    for s in SUFFIXES:
        p = scene_dir / f"cloud_bin_{k}{s}"
        if p.is_file():
            return p
    return None


class ThreeDMatchBenchmark(Sequence[Pair]):
    """The pairs of a 3DMatch-layout benchmark; indexing reads the two fragments.

    ``missing="error"`` (default) raises if a listed fragment is absent; ``"skip"`` keeps
    only pairs whose fragments exist (e.g. a partial copy of the test set); ``"keep"`` keeps
    every listed pair (paths ``None`` where absent: for counting and ground truth only).
    ``fragments`` keeps only pairs with both ends in that set (a split, e.g.
    ``devsplit.split_fragments("dev-val")``); ``split`` names a dev split directly (the dev
    scene only, its fragments).
    """

    def __init__(
        self,
        data_root: PathLike,
        benchmark: str = "3DMatch",
        benchmarks_dir: PathLike | None = None,
        *,
        scenes: Sequence[str] | None = None,
        missing: str = "error",
        fragments: Collection[int] | None = None,
        split: str | None = None,
    ) -> None:
        if split is not None:
            from .devsplit import DEV_SCENE, split_fragments

            fragments = split_fragments(split)
            scenes = [DEV_SCENE] if scenes is None else scenes
        self.fragments = None if fragments is None else frozenset(int(k) for k in fragments)
        if missing not in ("error", "skip", "keep"):
            raise ValueError(f"missing must be 'error', 'skip' or 'keep', got {missing!r}")
        self.data_root = Path(data_root)
        if not self.data_root.is_dir():
            raise ValueError(f"data_root {self.data_root} is not a directory")
        self.benchmark = benchmark
        self.gt_root = _find_gt_root(self.data_root, benchmark, benchmarks_dir)
        names = sorted(d.name for d in self.gt_root.iterdir() if (d / "gt.log").is_file())
        if scenes is not None:
            unknown = set(scenes) - set(names)
            if unknown:
                raise ValueError(f"scenes not in {self.gt_root}: {sorted(unknown)}")
            names = [s for s in names if s in set(scenes)]
        if not names:
            raise ValueError(f"{self.gt_root} holds no scene with a gt.log")
        self.pairs: list[PairInfo] = []
        for scene in names:
            self.pairs += self._scene_pairs(scene, missing)
        self.scenes = sorted({p.scene for p in self.pairs})

    def _scene_pairs(self, scene: str, missing: str) -> list[PairInfo]:
        gt = self.gt_root / scene
        info_path, ov_path = gt / "gt.info", gt / "gt_overlap.log"
        infos = (
            {(r.i, r.j): r.matrix for r in read_gt_info(info_path)} if info_path.is_file() else {}
        )
        overlaps = read_overlap_log(ov_path) if ov_path.is_file() else {}
        sdir = _scene_dir(self.data_root, scene)
        out = []
        for r in read_gt_log(gt / "gt.log"):
            if self.fragments is not None and not {r.i, r.j} <= self.fragments:
                continue
            src, tgt = _fragment(sdir, r.j), _fragment(sdir, r.i)
            if (src is None or tgt is None) and missing != "keep":
                if missing == "skip":
                    continue
                k = r.j if src is None else r.i
                raise ValueError(
                    f"fragment cloud_bin_{k} of scene {scene} not found under {self.data_root} "
                    "(pass missing='skip' to use only the pairs present)"
                )
            out.append(
                PairInfo(
                    scene,
                    r.i,
                    r.j,
                    r.n,
                    r.matrix,
                    infos.get((r.i, r.j)),
                    overlaps.get((r.i, r.j)),
                    src,
                    tgt,
                )
            )
        return out

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int) -> Pair:  # type: ignore[override]
        if not isinstance(k, int | np.integer):
            raise TypeError(f"index must be an int, got {type(k).__name__}")
        p = self.pairs[k]
        if p.source_path is None or p.target_path is None:
            raise ValueError(f"pair {p.i}-{p.j} of {p.scene}: fragment files are missing")
        fields = {f: getattr(p, f) for f in PairInfo.__dataclass_fields__}
        return Pair(**fields, source=read_points(p.source_path), target=read_points(p.target_path))

    def __iter__(self) -> Iterator[Pair]:
        for k in range(len(self)):
            yield self[k]

    def __repr__(self) -> str:
        return (
            f"ThreeDMatchBenchmark({self.benchmark}: {len(self)} pairs in "
            f"{len(self.scenes)} scenes, {self.data_root})"
        )
