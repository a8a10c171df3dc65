"""Geometry core against the reference implementations, in one run.

    python3 benches/bench_geometry.py [--sizes 10000,100000,1000000] [--threads 0]

Prints, for each size: `partition` (every scheme) against the same algorithm in
vectorised numpy and torch (benches/baselines.py) -- and, as "paper/bins", lahnet's
paper scheme against the cheapest numpy/torch reading of the paper (voted bins, argsort,
no tie key) -- and `voxel_downsample` against Open3D's
`voxel_down_sample` (skipped when Open3D is absent). Times are the best of several runs;
ratios are reference time / lahnet time. Writes results/bench_geometry.json.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import lahnet_rs as lr

sys.path.insert(0, str(Path(__file__).parent))
baselines = importlib.import_module("baselines")  # benches/baselines.py


def best(fn, repeats: int, *args, **kwargs) -> float:
    """Best wall time of ``fn(*args, **kwargs)`` over ``repeats`` runs after a warm-up."""
    fn(*args, **kwargs)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args, **kwargs)
        times.append(time.perf_counter() - t)
    return min(times)


def machine() -> dict:
    cpu = platform.processor()
    try:
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--threads", type=int, default=0, help="lahnet and torch threads (0 = all)")
    ap.add_argument("--window-size", type=int, default=128)
    ap.add_argument("--out", default="results/bench_geometry.json")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    lr.set_num_threads(args.threads)
    threads = lr.get_num_threads()
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        torch = None
    try:
        import open3d as o3d
    except ImportError:
        o3d = None
    info = {
        **machine(),
        "threads": threads,
        "numpy": np.__version__,
        "torch": torch.__version__ if torch else None,
        "open3d": o3d.__version__ if o3d else None,
        "lahnet": lr.__version__,
    }
    print(" ".join(f"{k}={v}" for k, v in info.items()))
    rows = []
    m = args.window_size
    print(f"\npartition (window {m}); times in ms, ratio = reference / lahnet")
    print(
        f"{'N':>9} {'scheme':<12}{'lahnet':>9}{'numpy':>10}{'ratio':>8}{'torch':>10}{'ratio':>8}"
        f"{'ns/(N log2 N)':>15}"
    )
    for n in sizes:
        pts = lr.data.synthetic_room(n, seed=n)
        reps = 3 if n >= 1_000_000 else 10
        # (label, lahnet scheme, baseline scheme)
        cases = [(s, s, s) for s in lr.SCHEMES] + [("paper/bins", "paper", "paper-bins")]
        for label, scheme, base in cases:
            few = max(2, reps // 3)
            t_lr = best(lr.partition, reps * 2, pts, m, scheme=scheme)
            t_np = best(baselines.numpy_partition, few, pts, m, base)
            t_th = best(baselines.torch_partition, few, pts, m, base) if torch else math.nan
            per = t_lr / (n * math.log2(n)) * 1e9
            rows.append(
                {
                    "op": "partition",
                    "n": n,
                    "scheme": label,
                    "lahnet_s": t_lr,
                    "numpy_s": t_np,
                    "torch_s": t_th,
                }
            )
            print(
                f"{n:>9} {label:<12}{t_lr * 1e3:>9.2f}{t_np * 1e3:>10.1f}{t_np / t_lr:>7.1f}x"
                f"{t_th * 1e3:>10.1f}{t_th / t_lr:>7.1f}x{per:>15.3f}"
            )
    print("\nvoxel_downsample (2.5 cm); times in ms, ratio = Open3D / lahnet")
    print(f"{'N':>9}{'voxels':>9}{'lahnet':>9}{'open3d':>10}{'ratio':>8}")
    for n in sizes:
        pts = lr.data.synthetic_room(n, seed=n)
        reps = 5 if n >= 1_000_000 else 20
        t_lr = best(lr.voxel_downsample, reps, pts, 0.025)
        k = len(lr.voxel_downsample(pts, 0.025))
        if o3d:
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
            t_o3 = best(pcd.voxel_down_sample, reps, 0.025)
        else:
            t_o3 = float("nan")
        rows.append(
            {"op": "voxel_downsample", "n": n, "voxels": k, "lahnet_s": t_lr, "open3d_s": t_o3}
        )
        print(f"{n:>9}{k:>9}{t_lr * 1e3:>9.2f}{t_o3 * 1e3:>10.1f}{t_o3 / t_lr:>7.1f}x")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": info, "rows": rows}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
