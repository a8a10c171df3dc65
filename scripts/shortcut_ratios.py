"""Where the rotation search's shortcut may be trusted (docs/evaluation.md, "Shortcut"):
for every pair of the dev scene's benchmarks in one split, the unturned source scored as
the shortcut scores it (sc2 inliers among every nearest feature of 5000 sampled voxels),
the share of its matches that are inliers, and whether its estimate is right (RRE < 15°,
RTE < 0.3 m). Prints the largest share a wrong estimate reached and how many pairs reach
each share, right and wrong.

    python3 scripts/shortcut_ratios.py --split dev-train [--weights default] [--threads 1]
"""

from __future__ import annotations

import argparse

import numpy as np

import lahnet_rs as lr
from lahnet_rs.data.devsplit import dev_paths, split_fragments
from lahnet_rs.metrics import rre, rte
from lahnet_rs.pipeline import resolve_model
from lahnet_rs.rotation_search import _prepare, _shortcut


def _share(model, src: np.ndarray, tgt: np.ndarray, voxel: float) -> tuple[float, np.ndarray]:
    """The shortcut's inlier share and estimate (search's own samples and seeds, seed 0)."""
    src, tgt, ti = _prepare(src, tgt, voxel, 5000, 0)
    track, _, _, _ = _shortcut(model, src, tgt, voxel, ti, 5000, 2 * voxel, 0)
    s = track.scored
    return s.count / max(len(s.correspondences), 1), s.transform


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=("dev-train", "dev-val"), required=True)
    ap.add_argument("--weights", default="default")
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    model = resolve_model(args.weights)
    root, gt = dev_paths()
    scene = "7-scenes-redkitchen"
    keep = set(split_fragments(args.split))
    cuts = (0.2, 0.3, 0.4, 0.5)
    print(
        f"| {args.split} | pairs | right | largest wrong share | "
        + " | ".join(f"share >= {c}: right / wrong" for c in cuts)
        + " |"
    )
    print("|---" * (4 + len(cuts)) + "|")
    for bench in ("3DMatch", "3DLoMatch"):
        rows = []
        for r in lr.read_gt_log(gt / bench / scene / "gt.log"):
            if r.i in keep and r.j in keep:
                src = lr.read_points(root / scene / f"cloud_bin_{r.j}.pth")
                tgt = lr.read_points(root / scene / f"cloud_bin_{r.i}.pth")
                share, est = _share(model, src, tgt, args.voxel)
                t = np.asarray(r.matrix)
                rows.append((share, rre(est, t) < 15 and rte(est, t) < 0.3))
        wrong = max((s for s, ok in rows if not ok), default=0.0)
        cells = [
            f"{sum(ok for s, ok in rows if s >= c)} / {sum(not ok for s, ok in rows if s >= c)}"
            for c in cuts
        ]
        right = sum(ok for _, ok in rows)
        print(f"| {bench} | {len(rows)} | {right} | {wrong:.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
