"""Would two-sided register lose pairs if a confident forward estimate were not searched
backwards (docs/evaluation.md, "Two-sided registration")? For every pair (j - i > 1) of the
dev scene's split that the shortcut does not keep: ``lr.register`` one-sided and two-sided
(the backward direction always searched), the forward estimate's inlier ratio, and both
results against the ground truth (RMSE <= 0.2 m); then, per threshold, the pairs whose
backward search it would skip and what that would lose or gain.

    python3 scripts/confident_forward.py --split dev-val --benchmark 3DMatch
                                         [--weights W] [--threads 1] [--jsonl F]
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", required=True, choices=("dev-train", "dev-val"))
    ap.add_argument("--benchmark", required=True, choices=("3DMatch", "3DLoMatch"))
    ap.add_argument("--weights", default="default")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--jsonl", help="also write one record per searched pair here")
    args = ap.parse_args()
    import torch

    import lahnet_rs as lr
    import lahnet_rs.pipeline as pl
    from lahnet_rs.evaluate import EvalConfig, benchmark_pairs
    from lahnet_rs.metrics import rmse_3dmatch

    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    pl.CONFIDENT_FORWARD = 2.0  # two-sided as before the rule: always search backwards
    model = pl.resolve_model(args.weights)
    cfg = EvalConfig(split=args.split, benchmark=args.benchmark, method="fpfh", out="unused")
    rows = []
    for pair in benchmark_pairs(cfg):
        if pair.j - pair.i <= 1:
            continue
        src, tgt = pair.load()
        fwd = lr.register(src, tgt, model=model, two_sided=False)
        if fwd.search_shortcut:
            continue
        two = lr.register(src, tgt, model=model)
        ok = [bool(rmse_3dmatch(r.transform, pair.transform, pair.info) <= 0.2) for r in (fwd, two)]
        rows.append({"key": pair.key, "ratio": fwd.inlier_ratio, "forward": ok[0], "two": ok[1]})
        print(rows[-1], flush=True)
    if args.jsonl:
        with open(args.jsonl, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    wrong = [r["ratio"] for r in rows if not r["forward"]]
    print(
        f"{args.split} {args.benchmark}: {len(rows)} searched pairs, forward right "
        f"{sum(r['forward'] for r in rows)}, two-sided right {sum(r['two'] for r in rows)}, "
        f"largest ratio of a wrong forward {max(wrong, default=float('nan')):.3f}"
    )
    for t in np.arange(0.1, 0.45, 0.05):
        skip = [r for r in rows if r["ratio"] >= t]
        lost = sum(r["two"] and not r["forward"] for r in skip)
        won = sum(r["forward"] and not r["two"] for r in skip)
        print(f"  ratio >= {t:.2f}: skips {len(skip)}, loses {lost}, gains {won}")


if __name__ == "__main__":
    main()
