"""How much of the matching failure is orientation? Matches each dev-val pair twice with the
bundled weights: the source as given, and the source first turned by its ground-truth
rotation (both clouds then share an orientation). Prints IR / FMR (non-mutual, 5000 points)
per rotation bin; the table in docs/evaluation.md ("Rotation search").

    python3 scripts/rotation_oracle.py --benchmark 3DMatch [--weights default] [--threads 1]
"""

from __future__ import annotations

import argparse

import numpy as np

import lahnet_rs as lr
from lahnet_rs.correspond import mutual_matches
from lahnet_rs.evaluate import EvalConfig, benchmark_pairs, residuals
from lahnet_rs.metrics import rre
from lahnet_rs.model import extract_features
from lahnet_rs.pipeline import model_voxel_size, resolve_model
from lahnet_rs.train import turn_by_truth


def inlier_ratio(model, src, tgt, truth, key: int, voxel: float) -> float:
    sp, sf, tp, tf = extract_features(model, src, tgt, voxel_size=voxel)
    rng = np.random.default_rng([0, key, 5000])
    si = rng.choice(len(sp), min(5000, len(sp)), replace=False)
    ti = rng.choice(len(tp), min(5000, len(tp)), replace=False)
    c = mutual_matches(sf[si], tf[ti], mutual=False)
    c = np.stack([si[c[:, 0]], ti[c[:, 1]]], 1)
    return float((residuals(sp, tp, c, truth) < 0.1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--benchmark", default="3DMatch", choices=("3DMatch", "3DLoMatch"))
    ap.add_argument("--weights", default="default")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    cfg = EvalConfig(split="dev-val", benchmark=args.benchmark, out="unused")
    model = resolve_model(args.weights, None)
    voxel = model_voxel_size(model)
    rows = []
    for p in benchmark_pairs(cfg):
        src, tgt = p.load()
        aligned, truth, _turn = turn_by_truth(src, p.transform)
        given = inlier_ratio(model, src, tgt, p.transform, p.key, voxel)
        both = inlier_ratio(model, aligned, tgt, truth, p.key, voxel)
        rows.append((rre(np.eye(4), p.transform), given, both))
    a = np.array(rows)
    print("rotation   pairs   IR given -> aligned   FMR given -> aligned")
    for lo, hi in ((0, 15), (15, 30), (30, 60), (60, 181), (0, 181)):
        m = (a[:, 0] >= lo) & (a[:, 0] < hi)
        if m.any():
            ir, fmr = a[m, 1:].mean(0), (a[m, 1:] >= 0.05).mean(0)
            label = "all" if (lo, hi) == (0, 181) else f"{lo}-{min(hi, 180)}°"
            ir_s, fmr_s = f"{ir[0]:.3f} -> {ir[1]:.3f}", f"{fmr[0]:.3f} -> {fmr[1]:.3f}"
            print(f"{label:>9} {m.sum():6d}   {ir_s}        {fmr_s}")


if __name__ == "__main__":
    main()
