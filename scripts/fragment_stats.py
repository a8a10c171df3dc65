"""Statistics that separate real fragments from synthetic ones (docs/datasets.md): the real
dev-train fragments (redkitchen 0-29) against the generator as it is and as it was before
the realistic-size filter, at 2.5 and 5 cm voxels.

    python3 scripts/fragment_stats.py --real ../shared/data/real/3dmatch-dev \
        --benchmarks ../shared/data/real/benchmarks [--pairs 12] [--seed 0]

Per fragment: voxels, longest bounding-box side, and from the 16 nearest voxels of every
voxel (PCA, eigenvalues l1 >= l2 >= l3): planarity (l2 - l3) / l1, curvature
l3 / (l1 + l2 + l3), roughness sqrt(l3) in mm, and the boundary share (voxels whose
neighbourhood centroid lies more than 0.5 voxel from them: edges and hole rims). Per pair:
the overlap (gt_overlap.log; for the real scene its 332 labelled 3DMatch + 3DLoMatch
pairs). Printed as medians with the 10th-90th percentiles.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import lahnet_rs as lr
from lahnet_rs.data import synth_indoor
from lahnet_rs.data.benchmark_files import read_overlap_log
from lahnet_rs.data.devsplit import DEV_SCENE, split_fragments

K = 16


def fragment_stats(points: np.ndarray, voxel: float) -> dict[str, float]:
    v = lr.voxel_downsample(points, voxel)
    _, idx = lr.knn(v, v, min(K, len(v)))
    nb = v[idx].astype(np.float64)  # (N, K, 3)
    centred = nb - nb.mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / K
    lam = np.linalg.eigvalsh(cov)[:, ::-1].clip(min=0)  # l1 >= l2 >= l3
    l1, l2, l3 = lam[:, 0] + 1e-12, lam[:, 1], lam[:, 2]
    offset = np.linalg.norm(nb.mean(1) - v, axis=1)
    return {
        "voxels": float(len(v)),
        "extent_m": float((v.max(0) - v.min(0)).max()),
        "planarity": float(np.median((l2 - l3) / l1)),
        "curvature": float(np.median(l3 / (l1 + l2 + l3))),
        "roughness_mm": float(1e3 * np.median(np.sqrt(l3))),
        "boundary_share": float((offset > 0.5 * voxel).mean()),
    }


def summarise(rows: list[dict[str, float]]) -> dict[str, str]:
    out = {}
    for key in rows[0]:
        x = np.array([r[key] for r in rows])
        lo, mid, hi = np.percentile(x, [10, 50, 90])
        digits = 0 if key == "voxels" else 3 if key in ("planarity", "curvature") else 2
        out[key] = f"{mid:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"
    return out


def real_set(root: Path, benchmarks: Path) -> tuple[list[np.ndarray], list[float]]:
    keep = set(split_fragments("dev-train"))
    clouds = [lr.read_points(root / DEV_SCENE / f"cloud_bin_{i}.pth") for i in sorted(keep)]
    overlaps = []
    for name in ("3DMatch", "3DLoMatch"):
        folder = benchmarks / name / DEV_SCENE
        labelled = {frozenset((r.source, r.target)) for r in lr.read_gt_log(folder / "gt.log")}
        overlaps += [
            ov
            for (i, j), ov in read_overlap_log(folder / "gt_overlap.log").items()
            if {i, j} <= keep and frozenset((i, j)) in labelled
        ]
    return clouds, overlaps


def synthetic_set(pairs: int, seed: int, sized: bool) -> tuple[list[np.ndarray], list[float]]:
    with tempfile.TemporaryDirectory() as tmp:
        synth_indoor(tmp, pairs, overlap=(0.1, 1.0), seed=seed, realistic_size=sized)
        clouds = [lr.read_points(f) for f in sorted(Path(tmp).rglob("cloud_bin_*.ply"))]
        overlaps = [
            ov for log in Path(tmp).rglob("gt_overlap.log") for ov in read_overlap_log(log).values()
        ]
    return clouds, overlaps


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--real", required=True, help="the dev scene folder (3dmatch-dev)")
    p.add_argument("--benchmarks", required=True, help="folder holding 3DMatch/, 3DLoMatch/")
    p.add_argument("--pairs", type=int, default=12, help="synthetic pairs per generator")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    sets = {
        "real dev-train (redkitchen 0-29)": real_set(Path(args.real), Path(args.benchmarks)),
        "synthetic, this generator": synthetic_set(args.pairs, args.seed, True),
        "synthetic, before the size filter": synthetic_set(args.pairs, args.seed, False),
    }
    for voxel in (0.025, 0.05):
        print(f"\n### {100 * voxel:g} cm voxels\n")
        header = None
        for name, (clouds, overlaps) in sets.items():
            s = summarise([fragment_stats(c, voxel) for c in clouds])
            ov = np.percentile(overlaps, [10, 50, 90])
            s["pair overlap"] = f"{ov[1]:.2f} ({ov[0]:.2f}-{ov[2]:.2f})"
            if header is None:
                header = list(s)
                print("| set (fragments) | " + " | ".join(header) + " |")
                print("|---" * (len(header) + 1) + "|")
            print(f"| {name} ({len(clouds)}) | " + " | ".join(s[k] for k in header) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
