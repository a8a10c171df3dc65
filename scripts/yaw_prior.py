"""How close the wall prior's candidates come to the true yaw (docs/evaluation.md, "Yaw
prior"): for every pair of the dev scene's benchmarks within one split, both clouds are
levelled by their estimated up, the truth between the levelled clouds is read as a yaw,
and the nearest of the prior's yaws (lahnet_rs.yaw) and of the 30° grid are compared with it.

    python3 scripts/yaw_prior.py [--voxel 0.05]
"""

from __future__ import annotations

import argparse

import numpy as np

import lahnet_rs as lr
from lahnet_rs.data.devsplit import dev_paths
from lahnet_rs.up import estimate_up, leveling
from lahnet_rs.yaw import prior, wall_histogram, yaw_gap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxel", type=float, default=0.05)
    args = ap.parse_args()
    root, gt = dev_paths()
    root = root / "7-scenes-redkitchen"
    ups, hists = {}, {}
    for f in range(60):
        u = estimate_up(lr.read_points(root / f"cloud_bin_{f}.pth"), args.voxel)
        ups[f] = leveling(u.direction)
        hists[f] = wall_histogram(u.normals, ups[f])
    print(
        "| pairs | benchmark | pairs | prior usable | a candidate within 5° / 10° / 20° "
        "| median error (prior / grid) | least peak ratio |\n|---|---|---|---|---|---|---|"
    )
    for bench in ("3DMatch", "3DLoMatch"):
        recs = lr.read_gt_log(gt / bench / root.name / "gt.log")
        for split, lo in (("dev-train", 0), ("dev-val", 30)):
            err, grid, usable, ratio = [], [], 0, []
            for r in recs:
                if not (lo <= r.i < lo + 30 and lo <= r.j < lo + 30):
                    continue
                # source j onto target i, between the levelled clouds: about a yaw
                rot = ups[r.i] @ np.asarray(r.matrix)[:3, :3] @ ups[r.j].T
                yaw = np.degrees(np.arctan2(rot[2, 0], rot[0, 0]))
                pr = prior(hists[r.j], hists[r.i])
                usable += pr.usable
                ratio.append(pr.peak_ratio)
                err.append(min((yaw_gap(y, yaw) for y in pr.yaws), default=180.0))
                grid.append(min(yaw_gap(30.0 * k, yaw) for k in range(12)))
            e = np.array(err)
            within = " / ".join(f"{100 * np.mean(e <= x):.1f}" for x in (5, 10, 20))
            print(
                f"| {split} | {bench} | {len(e)} | {usable} | {within} "
                f"| {np.median(e):.1f} / {np.median(grid):.1f} | {min(ratio):.2f} |"
            )


if __name__ == "__main__":
    main()
