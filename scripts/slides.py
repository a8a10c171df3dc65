"""With the ideal rotation, does sc2 find the translation? Turns each dev pair's source by its
ground-truth rotation (the yaw candidate a perfect search would keep), describes it, matches
every nearest feature of 5000 sampled voxels and runs sc2 (2 voxels, 5 runner-ups). Prints
how many pairs register, how many failures have a right runner-up, and the failures' inliers
under the truth against sc2's slid fit (docs/evaluation.md, "What is left is the features'").

    python3 scripts/slides.py --benchmark 3DLoMatch --split dev-train --weights W [--jsonl F]
"""

from __future__ import annotations

import argparse
import json
import statistics

import numpy as np

import lahnet_rs as lr
import lahnet_rs.rotation_search as rs
from lahnet_rs.evaluate import EvalConfig, benchmark_pairs
from lahnet_rs.metrics import rmse_3dmatch
from lahnet_rs.pipeline import model_voxel_size, resolve_model


def one_pair(model, pair, voxel: float) -> dict:
    src, tgt = pair.load()
    rot = pair.transform[:3, :3]
    turned = (src @ rot.T).astype(np.float32)  # now only a translation from the target
    pts, feats, tp, tfs = rs._features(model, [turned], tgt, voxel)
    ti = np.random.default_rng([0, pair.key]).choice(len(tp), min(5000, len(tp)), replace=False)
    d = 2 * voxel
    s = rs._score(pts[0], feats[0], tp, tfs[0], ti, 5000, d, [0, pair.key], "sc2", 5)
    c = s.correspondences
    p, q = pts[0][s.source_index][c[:, 0]], tp[ti][c[:, 1]]
    truth = int((np.linalg.norm(p + pair.transform[:3, 3] - q, axis=1) < d).sum())

    def ok(t: np.ndarray) -> bool:
        return bool(rmse_3dmatch(rs.unturned(t, rot), pair.transform, pair.info) <= 0.2)

    alts = [ok(a.transform) for a in (s.result.alternatives if s.result else [])]
    slide = float(np.linalg.norm(s.transform[:3, 3] - pair.transform[:3, 3]))
    return dict(key=pair.key, truth=truth, sc2=s.count, ok=ok(s.transform), alts=alts, slide=slide)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", default="3DLoMatch")
    ap.add_argument("--split", default="dev-train")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--jsonl", default=None)
    a = ap.parse_args()
    lr.set_num_threads(a.threads)
    model = resolve_model(a.weights)
    voxel = model_voxel_size(model)
    cfg = EvalConfig(benchmark=a.benchmark, split=a.split, method="fpfh", out="unused")
    rows = [one_pair(model, p, voxel) for p in benchmark_pairs(cfg) if p.j - p.i > 1]
    if a.jsonl:
        with open(a.jsonl, "w") as fh:
            fh.writelines(json.dumps(r) + "\n" for r in rows)
    fails = [r for r in rows if not r["ok"]]
    print(
        f"{a.benchmark} {a.split}: sc2 with the ideal rotation registers "
        f"{len(rows) - len(fails)} of {len(rows)}"
    )
    if fails:
        more = sum(r["sc2"] > r["truth"] for r in fails)
        print(
            f"failures {len(fails)}: slid fit has more inliers than the truth in {more}; "
            f"a right runner-up in {sum(any(r['alts']) for r in fails)}; median inliers "
            f"truth {statistics.median(r['truth'] for r in fails)} vs slid "
            f"{statistics.median(r['sc2'] for r in fails)}; slides "
            f"{min(r['slide'] for r in fails):.2f}-{max(r['slide'] for r in fails):.2f} m"
        )


if __name__ == "__main__":
    main()
