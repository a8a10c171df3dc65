"""`lahnet register` against Open3D FPFH + RANSAC on the real pairs, one run.

    python3 benches/bench_register.py [--shared ../shared] [--threads 2] [--repeats 3]
                                      [--no-shortcut]

The three real 3DMatch pairs of ``shared/data/real/3dmatch_7-scenes-redkitchen``: wall time
of ``lr.register`` with the bundled weights at their voxel size (voxelise, plan, features,
matching, estimation; defaults) and of Open3D's voxel_down_sample + normals + FPFH +
``registration_ransac_based_on_feature_matching`` (mutual filter, 50 000 iterations,
confidence 0.999) at the same voxel size, median of ``--repeats``; success against the
ground truth (RRE < 15°, RTE < 0.3 m) for both. ``--no-shortcut`` runs the rotation search
on every pair (``shortcut=False``). The "full sc2" column is ``lr.register(...,
sc2_sample=0)`` (no sampled first pass in the shortcut's sc2), timed alternately in the same
run. Open3D is an optional dependency: without it only lahnet's columns are printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-shortcut", action="store_true")
    args = ap.parse_args()
    import torch

    import lahnet_rs as lr
    from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
    from lahnet_rs.evaluate import open3d_fpfh_ransac
    from lahnet_rs.metrics import rre, rte
    from lahnet_rs.pipeline import model_for_inference, model_voxel_size

    torch.set_num_threads(args.threads)
    has_o3d = importlib.util.find_spec("open3d") is not None
    lr.set_num_threads(args.threads)
    real = args.shared / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    bench = ThreeDMatchBenchmark(str(real.parent), "3DMatch", missing="skip")
    model = model_for_inference("default", None)  # what register loads
    v = model_voxel_size(model)
    ok = lambda t, gt: rre(t, gt) < 15 and rte(t, gt) < 0.3  # noqa: E731
    print(
        f"register vs Open3D FPFH + RANSAC, {v} m voxels, {args.threads} threads, median "
        f"of {args.repeats}, shortcut {'off' if args.no_shortcut else 'on'}"
    )
    print(
        f"{'pair':<6}{'lahnet s':>10}{'ok':>4}{'full sc2 s':>12}{'ok':>4}{'ratio':>7}"
        f"{'Open3D s':>10}{'ok':>4}{'ratio':>8}"
    )
    ratios = []
    opts = {"shortcut": not args.no_shortcut}
    lr.register(bench[0].source, bench[0].target, model=model, **opts)  # warm up
    for p in bench:
        ours, full, theirs = [], [], []
        t_o3d = None
        for _ in range(args.repeats):
            t = time.perf_counter()
            r = lr.register(p.source, p.target, model=model, **opts)
            ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            r0 = lr.register(p.source, p.target, model=model, sc2_sample=0, **opts)
            full.append(time.perf_counter() - t)
            if has_o3d:
                t = time.perf_counter()
                t_o3d = open3d_fpfh_ransac(p.source, p.target, v)
                theirs.append(time.perf_counter() - t)
        a, a0 = float(np.median(ours)), float(np.median(full))
        line = (
            f"{p.i}-{p.j:<4}{a:>10.3f}{'y' if ok(r.transform, p.transform) else 'n':>4}"
            f"{a0:>12.3f}{'y' if ok(r0.transform, p.transform) else 'n':>4}{a / a0:>6.2f}x"
        )
        if t_o3d is not None:
            b = float(np.median(theirs))
            ratios.append(a / b)
            line += f"{b:>10.3f}{'y' if ok(t_o3d, p.transform) else 'n':>4}{a / b:>7.2f}x"
        print(line)
    if ratios:
        print(f"lahnet / Open3D time: median {np.median(ratios):.2f}x (target <= 0.5x)")


if __name__ == "__main__":
    main()
