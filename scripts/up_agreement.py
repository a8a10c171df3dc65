"""How well estimated up directions agree under the ground truth (docs/evaluation.md,
"Levelling"): for every pair of the dev scene's benchmarks within one split, the angle
between R u_j and u_i, against the same for the cameras' y axes.

    python3 scripts/up_agreement.py [--voxel 0.05]
"""

from __future__ import annotations

import argparse

import numpy as np

import lahnet_rs as lr
from lahnet_rs.data.devsplit import dev_paths
from lahnet_rs.up import estimate_up


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b)))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxel", type=float, default=0.05)
    args = ap.parse_args()
    root, gt = dev_paths()
    root = root / "7-scenes-redkitchen"
    scene = root.name
    clouds = {f: lr.read_points(root / f"cloud_bin_{f}.pth") for f in range(60)}
    ups = {f: estimate_up(p, args.voxel) for f, p in clouds.items()}
    print("not estimated:", [f for f, u in ups.items() if not u.estimated])
    y = np.array([0.0, 1.0, 0.0])
    print("| pairs | benchmark | pairs | estimated up | camera y |\n|---|---|---|---|---|")
    for bench in ("3DMatch", "3DLoMatch"):
        recs = lr.read_gt_log(gt / bench / scene / "gt.log")
        for split, lo in (("dev-train", 0), ("dev-val", 30)):
            e, ey = [], []
            for r in recs:
                if lo <= r.i < lo + 30 and lo <= r.j < lo + 30:
                    rot = np.asarray(r.matrix)[:3, :3]
                    e.append(_angle(rot @ ups[r.j].direction, ups[r.i].direction))
                    ey.append(_angle(rot @ y, y))
            cells = [
                " / ".join(f"{v:.1f}" for v in (np.median(a), np.percentile(a, 90), max(a)))
                for a in (e, ey)
            ]
            print(f"| {split} | {bench} | {len(e)} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
