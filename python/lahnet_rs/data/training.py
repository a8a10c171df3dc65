"""Training-pair lists in the layouts of the reference codebases, as one
:class:`TrainingPair` type (source path, target path, source->target transform, overlap).

* FCGF (``lib/data_loaders.py``): ``<root>/*.npz`` fragments (points under ``pcd``, all of a
  scene in one world frame, so the ground truth is the identity) and pair lists
  ``<root>/<scene>*-0.30.txt`` of lines ``file0 file1 overlap``.
* Predator (``configs/indoor/train_info.pkl``, ``3DMatch.pkl``-style): a dict of ``src``,
  ``tgt`` (paths relative to the data root), ``rot`` (N, 3, 3), ``trans`` (N, 3, 1),
  ``overlap``; the transform maps src to tgt.
* GeoTransformer (``metadata/train.pkl``): a list of dicts with ``pcd0`` (ref = target),
  ``pcd1`` (src), ``rotation``, ``translation`` (src -> ref), ``overlap``, ``scene_name``.
* Any 3DMatch-layout benchmark (real or ``lahnet synth``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from . import safe_pickle
from .threedmatch import ThreeDMatchBenchmark

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class TrainingPair:
    source: Path
    target: Path
    transform: npt.NDArray[np.float64]  # (4, 4) source -> target
    overlap: float | None = None
    scene: str = ""


def _rt(rot: npt.ArrayLike, trans: npt.ArrayLike) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.asarray(rot, dtype=np.float64).reshape(3, 3)
    t[:3, 3] = np.asarray(trans, dtype=np.float64).reshape(3)
    return t


def fcgf_pairs(
    root: PathLike, *, overlap: float = 0.30, scenes: Sequence[str] | None = None
) -> list[TrainingPair]:
    """Pairs of FCGF's 3DMatch training layout (``<scene>*-<overlap>.txt`` lists)."""
    root = Path(root)
    lists = sorted(root.glob(f"*{overlap:.2f}.txt"))
    if scenes is not None:
        lists = [p for p in lists if any(p.name.startswith(s) for s in scenes)]
    if not lists:
        raise ValueError(f"no FCGF pair lists *{overlap:.2f}.txt under {root}")
    out = []
    for lst in lists:
        for k, line in enumerate(lst.read_text().splitlines()):
            v = line.split()
            if not v:
                continue
            if len(v) < 2:
                raise ValueError(f"{lst}:{k + 1}: expected 'file0 file1 [overlap]'")
            ov = float(v[2]) if len(v) > 2 else None
            out.append(
                TrainingPair(root / v[1], root / v[0], np.eye(4), ov, lst.name.split("@")[0])
            )
    return out


def predator_pairs(info: PathLike, data_root: PathLike) -> list[TrainingPair]:
    """Pairs of Predator's ``train_info.pkl`` / ``3DMatch.pkl`` (restricted unpickling)."""
    d = safe_pickle.load(info)
    try:
        src, tgt, rot, trans = d["src"], d["tgt"], d["rot"], d["trans"]
    except (KeyError, TypeError):
        raise ValueError(f"{info}: expected a dict with src, tgt, rot, trans") from None
    ov = d.get("overlap", [None] * len(src))
    root = Path(data_root)
    return [
        TrainingPair(
            root / s, root / t, _rt(r, tr), None if o is None else float(o), Path(s).parent.name
        )
        for s, t, r, tr, o in zip(src, tgt, rot, trans, ov, strict=True)
    ]


def geotransformer_pairs(metadata: PathLike, data_root: PathLike) -> list[TrainingPair]:
    """Pairs of GeoTransformer's ``metadata/train.pkl`` (pcd1 = source, pcd0 = target)."""
    entries = safe_pickle.load(metadata)
    root = Path(data_root)
    out = []
    for e in entries:
        try:
            out.append(
                TrainingPair(
                    root / e["pcd1"],
                    root / e["pcd0"],
                    _rt(e["rotation"], e["translation"]),
                    float(e["overlap"]) if "overlap" in e else None,
                    str(e.get("scene_name", "")),
                )
            )
        except (KeyError, TypeError):
            raise ValueError(
                f"{metadata}: entries need pcd0, pcd1, rotation, translation"
            ) from None
    return out


def benchmark_pairs(bench: ThreeDMatchBenchmark) -> list[TrainingPair]:
    """The pairs of a 3DMatch-layout benchmark as training pairs (synthetic data)."""
    return [
        TrainingPair(p.source_path, p.target_path, p.transform, p.overlap, p.scene)
        for p in bench.pairs
        if p.source_path is not None and p.target_path is not None
    ]
