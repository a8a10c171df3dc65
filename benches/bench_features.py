"""Feature extraction of LAHNet vs the FCGF configuration of the same code, one run.

    python3 benches/bench_features.py [--shared ../shared] [--threads 2] [--repeats 3]

On a real 3DMatch pair (7-scenes-redkitchen cloud_bin_0 / cloud_bin_1, 2.5 cm voxels):
geometry-plan time (Rust, both clouds), forward time under ``no_grad`` (best of
``--repeats``), FES = forward seconds per voxel of the pair (the paper's s/point), peak
resident memory, and forward + backward time of one training pair (train mode, a scalar
loss on both outputs). Each configuration runs in its own process so peak memory is its
own. Writes results/bench_features.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

CONFIGS = {
    "LAHNet": {},
    "FCGF": {"group_transformer": False, "interaction_transformer": False},
}


def worker(name: str, shared: Path, repeats: int) -> dict:
    import torch

    import lahnet_rs as lr

    real = shared / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    clouds = [lr.read_points(real / f"cloud_bin_{i}.ply") for i in (0, 1)]
    torch.manual_seed(0)
    model = lr.LAHNet(**CONFIGS[name]).eval()
    coords = [lr.voxelize(c, 0.025)[0] for c in clouds]
    t = time.perf_counter()
    plans = [model.plan(c) for c in coords]
    plan_s = time.perf_counter() - t
    n = sum(len(c) for c in coords)
    fwd = math.inf
    with torch.no_grad():
        model(*plans)
        for _ in range(repeats):
            t = time.perf_counter()
            model(*plans)
            fwd = min(fwd, time.perf_counter() - t)
    model.train()
    fb = math.inf
    for _ in range(repeats):
        model.zero_grad(set_to_none=True)
        t = time.perf_counter()
        fp, fq = model(*plans)
        (fp.square().sum() + fq.sum()).backward()
        fb = min(fb, time.perf_counter() - t)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10  # KiB -> MiB
    return {
        "config": name,
        "voxels": n,
        "plan_s": plan_s,
        "forward_s": fwd,
        "fes_s_per_point": fwd / n,
        "forward_backward_s": fb,
        "peak_rss_mib": rss,
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--worker", choices=list(CONFIGS))
    args = ap.parse_args()
    if args.worker:
        import torch

        import lahnet_rs as lr

        torch.set_num_threads(args.threads)
        lr.set_num_threads(args.threads)
        print(json.dumps(worker(args.worker, args.shared, args.repeats)))
        return
    rows = []
    for name in CONFIGS:
        cmd = [
            sys.executable,
            __file__,
            "--worker",
            name,
            "--shared",
            str(args.shared),
            "--threads",
            str(args.threads),
            "--repeats",
            str(args.repeats),
        ]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    print(
        f"\nfeature extraction, real 3DMatch pair at 2.5 cm, CPU, {args.threads} threads "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cpus)"
    )
    hdr = (
        f"{'config':<8}{'voxels':>8}{'params':>10}{'plan ms':>9}{'fwd s':>8}"
        f"{'FES s/pt':>11}{'fwd+bwd s':>11}{'peak MiB':>10}"
    )
    print(hdr)
    for r in rows:
        print(
            f"{r['config']:<8}{r['voxels']:>8}{r['parameters']:>10}{1e3 * r['plan_s']:>9.0f}"
            f"{r['forward_s']:>8.3f}{r['fes_s_per_point']:>11.2e}"
            f"{r['forward_backward_s']:>11.3f}{r['peak_rss_mib']:>10.0f}"
        )
    lah, fcgf = rows
    print(
        f"LAHNet / FCGF: forward {lah['forward_s'] / fcgf['forward_s']:.2f}x, "
        f"forward+backward {lah['forward_backward_s'] / fcgf['forward_backward_s']:.2f}x "
        "(target <= 1.5x)"
    )
    out = Path("results")
    out.mkdir(exist_ok=True)
    (out / "bench_features.json").write_text(
        json.dumps({"threads": args.threads, "rows": rows}, indent=2) + "\n"
    )


if __name__ == "__main__":
    main()
