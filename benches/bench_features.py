"""Feature extraction of LAHNet vs the FCGF configuration of the same code, one run, for
each sparse-convolution backend (the Rust CPU kernel and the torch reference path).

    python3 benches/bench_features.py [--shared ../shared] [--threads 2] [--repeats 3]
        [--voxel 0.025] [--backends rust,torch]

On a real 3DMatch pair (7-scenes-redkitchen cloud_bin_0 / cloud_bin_1, 2.5 cm voxels):
geometry-plan time (Rust, both clouds), forward time under ``no_grad`` (best of
``--repeats``; batching included), inference time (``extract_features``' path: the
torch-free ConvNet for a convolution-only model on the Rust backend, else the torch
network with batch norm folded under ``inference_mode``), FES = inference seconds per voxel
of the pair (the paper's s/point), peak resident memory, and forward + backward time of
one training pair (train mode, a scalar loss on both outputs). Each configuration runs in
its own process so peak memory is its own. Writes results/bench_features.json.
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
from typing import Any

CONFIGS = {
    "LAHNet": {},
    "FCGF": {"group_transformer": False, "interaction_transformer": False},
    "shipped": None,  # the bundled default weights (FCGF configuration, 16-128 channels)
}


def worker(name: str, shared: Path, repeats: int, voxel: float, device: str) -> dict:
    import torch

    import lahnet_rs as lr
    from lahnet_rs.model.describe import cpu_engine
    from lahnet_rs.model.fold import inference_model, inference_threads

    real = shared / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    clouds = [lr.read_points(real / f"cloud_bin_{i}.ply") for i in (0, 1)]
    torch.manual_seed(0)
    cfg = CONFIGS[name]
    if cfg is None:
        from lahnet_rs.pipeline import resolve_model

        model = resolve_model("default").eval()
    else:
        model = lr.LAHNet(**cfg).eval()
    model = model.to(device)
    sync = torch.cuda.synchronize if model.device.type == "cuda" else (lambda: None)
    coords = [lr.voxelize(c, voxel)[0] for c in clouds]
    t = time.perf_counter()
    plans = [model.plan(c) for c in coords]
    plan_s = time.perf_counter() - t
    n = sum(len(c) for c in coords)

    def best(net: Any) -> float:
        """Best of ``repeats`` forwards after one warm-up."""
        net(*plans)
        out = math.inf
        for _ in range(repeats):
            t = time.perf_counter()
            net(*plans)
            sync()
            out = min(out, time.perf_counter() - t)
        return out

    with torch.no_grad():
        fwd = best(model)
    engine = cpu_engine(model)  # what extract_features runs: the ConvNet where it can
    if engine is not None:
        inf = best(lambda a, b: engine.describe([a, b]))
    else:
        with torch.inference_mode(), inference_threads(model):
            inf = best(inference_model(model))
    model.train()
    fb = math.inf
    for _ in range(repeats):
        model.zero_grad(set_to_none=True)
        t = time.perf_counter()
        fp, fq = model(*plans)
        (fp.square().sum() + fq.sum()).backward()
        sync()
        fb = min(fb, time.perf_counter() - t)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10  # KiB -> MiB
    return {
        "config": name,
        "backend": os.environ.get("LAHNET_SPARSE", "auto") if device == "cpu" else device,
        "voxels": n,
        "plan_s": plan_s,
        "forward_s": fwd,
        "inference_s": inf,
        "fes_s_per_point": inf / n,
        "forward_backward_s": fb,
        "peak_rss_mib": rss,
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--voxel", type=float, default=0.025)
    ap.add_argument("--backends", default="rust,torch")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--device", default="cpu", help="cpu or cuda (the torch path runs there)")
    ap.add_argument("--worker", choices=list(CONFIGS))
    args = ap.parse_args()
    if args.worker:
        import torch

        import lahnet_rs as lr

        torch.set_num_threads(args.threads)
        lr.set_num_threads(args.threads)
        print(json.dumps(worker(args.worker, args.shared, args.repeats, args.voxel, args.device)))
        return
    rows = []
    configs = args.configs.split(",")
    backends = args.backends.split(",") if args.device == "cpu" else ["torch"]
    for name, backend in [(c, b) for b in backends for c in configs]:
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
            "--voxel",
            str(args.voxel),
            "--device",
            args.device,
        ]
        env = {**os.environ, "LAHNET_SPARSE": backend}
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    print(
        f"\nfeature extraction, real 3DMatch pair at {100 * args.voxel:g} cm, CPU, "
        f"{args.threads} threads "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cpus)"
    )
    hdr = (
        f"{'config':<8}{'backend':<8}{'voxels':>8}{'params':>10}{'plan ms':>9}{'fwd s':>8}"
        f"{'infer s':>9}{'FES s/pt':>11}{'fwd+bwd s':>11}{'peak MiB':>10}"
    )
    print(hdr)
    for r in rows:
        print(
            f"{r['config']:<8}{r['backend']:<8}{r['voxels']:>8}{r['parameters']:>10}"
            f"{1e3 * r['plan_s']:>9.0f}{r['forward_s']:>8.3f}{r['inference_s']:>9.3f}"
            f"{r['fes_s_per_point']:>11.2e}{r['forward_backward_s']:>11.3f}"
            f"{r['peak_rss_mib']:>10.0f}"
        )
    by = {(r["config"], r["backend"]): r for r in rows}
    for b in args.backends.split(","):
        if ("LAHNet", b) not in by or ("FCGF", b) not in by:
            continue
        lah, fcgf = by[("LAHNet", b)], by[("FCGF", b)]
        print(
            f"{b}: LAHNet / FCGF forward {lah['forward_s'] / fcgf['forward_s']:.2f}x, "
            f"forward+backward {lah['forward_backward_s'] / fcgf['forward_backward_s']:.2f}x"
        )
    for c in configs:
        if (c, "torch") in by and (c, "rust") in by:
            t, r = by[(c, "torch")], by[(c, "rust")]
            inf = t["inference_s"] / r["inference_s"]
            fb = t["forward_backward_s"] / r["forward_backward_s"]
            print(f"{c}: torch path / Rust kernel: inference {inf:.2f}x, fwd+bwd {fb:.2f}x")
    out = Path("results")
    out.mkdir(exist_ok=True)
    (out / "bench_features.json").write_text(
        json.dumps({"threads": args.threads, "rows": rows}, indent=2) + "\n"
    )


if __name__ == "__main__":
    main()
