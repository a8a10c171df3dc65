"""Where feature extraction and a training step spend their time, by operator class.

    python3 scripts/profile_features.py [--shared ../shared] [--voxel 0.025] [--threads 2]
        [--weights default | --config fcgf|lahnet]

Runs the real pair (redkitchen cloud_bin_0 / cloud_bin_1) through torch.profiler: the plan
(Rust), one forward under inference, one forward + backward in train mode, and prints the
self CPU time of every operator grouped into sparse-conv gather / matmul / scatter, batch
norm, attention, elementwise and other (docs/performance.md).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

GROUPS = {
    "gather (index_select)": ("aten::index_select",),
    "matmul (mm/addmm)": ("aten::mm", "aten::addmm", "aten::bmm", "aten::matmul", "aten::linear"),
    "scatter (index_add_)": ("aten::index_add_", "aten::index_add", "aten::scatter_add_"),
    "batch norm": (
        "aten::native_batch_norm",
        "aten::native_batch_norm_backward",
        "aten::batch_norm",
    ),
    "attention (softmax/sdpa)": (
        "aten::_softmax",
        "aten::_softmax_backward_data",
        "aten::scaled_dot_product_attention",
    ),
    "allocation/zero/copy": (
        "aten::zeros",
        "aten::zero_",
        "aten::zeros_like",
        "aten::empty",
        "aten::fill_",
        "aten::copy_",
        "aten::cat",
        "aten::clone",
    ),
    "elementwise (relu/add/mul)": (
        "aten::relu",
        "aten::add",
        "aten::add_",
        "aten::mul",
        "aten::threshold_backward",
        "aten::clamp_min",
        "aten::sum",
        "aten::div",
        "aten::norm",
        "aten::linalg_vector_norm",
    ),
}


def group(name: str) -> str:
    for g, names in GROUPS.items():
        if name in names:
            return g
    return "other"


def table(prof, title: str) -> None:
    acc: dict[str, float] = defaultdict(float)
    ops: dict[str, float] = defaultdict(float)
    for e in prof.key_averages():
        acc[group(e.key)] += e.self_cpu_time_total / 1e3
        ops[e.key] += e.self_cpu_time_total / 1e3
    total = sum(acc.values())
    print(f"\n{title}: {total:.0f} ms of operator self time")
    for g, ms in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"  {g:<28} {ms:8.1f} ms  {100 * ms / total:5.1f} %")
    top = sorted(ops.items(), key=lambda kv: -kv[1])[:8]
    print("  top operators: " + ", ".join(f"{k} {v:.0f}" for k, v in top))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--voxel", type=float, default=0.025)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--config", choices=["default", "fcgf", "lahnet"], default="default")
    args = ap.parse_args()
    import torch
    from torch.profiler import ProfilerActivity, profile

    import lahnet_rs as lr

    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    real = args.shared / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    clouds = [lr.read_points(real / f"cloud_bin_{i}.ply") for i in (0, 1)]
    if args.config == "default":
        from lahnet_rs.pipeline import resolve_model

        model = resolve_model("default")
    else:
        torch.manual_seed(0)
        off = {"group_transformer": False, "interaction_transformer": False}
        model = lr.LAHNet(**(off if args.config == "fcgf" else {}))
    coords = [lr.voxelize(c, args.voxel)[0] for c in clouds]
    t = time.perf_counter()
    plans = [model.plan(c) for c in coords]
    print(
        f"{args.config}, {args.voxel} m, {sum(map(len, coords))} voxels, "
        f"{args.threads} threads: plan {1e3 * (time.perf_counter() - t):.0f} ms"
    )
    model.eval()
    with torch.inference_mode():
        model(*plans)
        with profile(activities=[ProfilerActivity.CPU]) as p:
            t = time.perf_counter()
            model(*plans)
            print(f"forward (inference) {1e3 * (time.perf_counter() - t):.0f} ms")
    table(p, "forward")
    model.train()
    fp, fq = model(*plans)
    (fp.square().sum() + fq.sum()).backward()
    with profile(activities=[ProfilerActivity.CPU]) as p:
        t = time.perf_counter()
        fp, fq = model(*plans)
        (fp.square().sum() + fq.sum()).backward()
        print(f"forward+backward (train) {1e3 * (time.perf_counter() - t):.0f} ms")
    table(p, "forward+backward")


if __name__ == "__main__":
    main()
