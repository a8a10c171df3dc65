"""Registers every dev pair one-sided both ways (source onto target, and target onto source,
inverted) and two-sided (`lr.register`'s default, which judges the two by their ICP fit),
and prints how often each direction, either, "keep the direction with more inliers" and the
two-sided default succeed (RMSE <= 0.2 m under gt.info, pairs with j - i > 1).

    python3 scripts/two_sided.py --benchmark 3DLoMatch --split dev-val [--weights W]
        [--shard I/N] [--jsonl OUT]

Each pair's record goes to ``--jsonl`` (one JSON line); run shards in parallel and pass
their files to ``--summarize F [F ...]`` to print the table (docs/evaluation.md,
"Two-sided registration"). ``--judges F [F ...]`` (with the same --benchmark / --split)
scores other rules for picking a direction on the records' two transforms: more inliers,
the share of source points within 10 cm after the estimate, ICP fitness, ICP inlier RMSE
(``pipeline.two_sided_judge``'s rule).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import lahnet_rs as lr
from lahnet_rs.evaluate import EvalConfig, benchmark_pairs
from lahnet_rs.metrics import rmse_3dmatch, rre
from lahnet_rs.pipeline import resolve_model


def both_ways(model: Any, pair: Any) -> dict[str, Any]:
    src, tgt = pair.load()
    f = lr.register(src, tgt, model=model, two_sided=False)
    b = lr.register(tgt, src, model=model, two_sided=False)
    tb = np.linalg.inv(b.transform)
    two = lr.register(src, tgt, model=model)
    return {
        "key": pair.key,
        "angle": rre(np.eye(4), pair.transform),
        "ok_f": bool(rmse_3dmatch(f.transform, pair.transform, pair.info) <= 0.2),
        "ok_b": bool(rmse_3dmatch(tb, pair.transform, pair.info) <= 0.2),
        "ok_two_sided": bool(rmse_3dmatch(two.transform, pair.transform, pair.info) <= 0.2),
        "reversed": two.reversed,
        "n_f": f.num_inliers,
        "n_b": b.num_inliers,
        "shortcut_f": f.search_shortcut,
        "agree_deg": rre(f.transform, tb),
        "transform_f": f.transform.tolist(),
        "transform_b": tb.tolist(),
    }


def summarize(records: list[dict[str, Any]]) -> str:
    n = len(records)
    fwd = sum(r["ok_f"] for r in records)
    bwd = sum(r["ok_b"] for r in records)
    either = sum(r["ok_f"] or r["ok_b"] for r in records)
    keep = sum(r["ok_f"] if r["n_f"] >= r["n_b"] else r["ok_b"] for r in records)
    return (
        f"pairs={n} forward={fwd} backward={bwd} either={either} "
        f"more_inliers={keep} two_sided={sum(r.get('ok_two_sided', False) for r in records)} "
        f"reversed={sum(r.get('reversed', False) for r in records)} "
        f"forward_shortcuts={sum(r['shortcut_f'] for r in records)}"
    )


def judges(cfg: EvalConfig, records: list[dict[str, Any]]) -> str:
    """Successes of each direction-picking rule (True: keep the forward one)."""
    pairs = {p.key: p for p in benchmark_pairs(cfg)}
    rows = []
    for r in records:
        src, tgt = pairs[r["key"]].load()
        s, t = lr.voxel_downsample(src, 0.05), lr.voxel_downsample(tgt, 0.05)
        row = dict(r)
        for side in "fb":
            m = np.asarray(r["transform_" + side])
            d, _ = lr.knn(t, (s @ m[:3, :3].T + m[:3, 3]).astype(np.float32), 1)
            row["near_" + side] = float((d[:, 0] < 0.1).mean())
            fit = lr.icp(s, t, m, max_distance=0.1)
            row["icp_" + side], row["rmse_" + side] = fit.fitness, fit.inlier_rmse
        rows.append(row)
    rules = {
        "more_inliers": lambda r: r["n_f"] >= r["n_b"],
        "near_share": lambda r: r["near_f"] >= r["near_b"],
        "icp_fitness": lambda r: r["icp_f"] >= r["icp_b"],
        "icp_rmse": lambda r: r["rmse_f"] <= r["rmse_b"],
    }
    got = {k: sum(r["ok_f"] if rule(r) else r["ok_b"] for r in rows) for k, rule in rules.items()}
    return f"pairs={len(rows)} " + " ".join(f"{k}={v}" for k, v in got.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", default="3DLoMatch", choices=("3DMatch", "3DLoMatch"))
    ap.add_argument("--split", default="dev-val", choices=("dev-train", "dev-val"))
    ap.add_argument("--weights", default="default")
    ap.add_argument("--shard", default="0/1", help="i/n: this process's share of the pairs")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--jsonl", help="append each pair's record here")
    ap.add_argument("--summarize", nargs="+", help="only print the table of these record files")
    ap.add_argument("--judges", nargs="+", help="only score direction-picking rules on these")
    args = ap.parse_args()
    files = args.summarize or args.judges or []
    recs = [json.loads(line) for f in files for line in Path(f).read_text().splitlines()]
    # Only the pair list is read: method="fpfh" keeps EvalConfig from resolving a model.
    cfg = EvalConfig(benchmark=args.benchmark, split=args.split, method="fpfh", out="unused")
    if args.summarize:
        print(summarize(recs))
        return
    if args.judges:
        lr.set_num_threads(args.threads)
        print(judges(cfg, recs))
        return
    lr.set_num_threads(args.threads)
    i, n = (int(x) for x in args.shard.split("/"))
    model = resolve_model(args.weights)
    recs = []
    for pair in benchmark_pairs(cfg):
        if pair.key % n != i or pair.j - pair.i <= 1:
            continue
        rec = both_ways(model, pair)
        recs.append(rec)
        if args.jsonl:
            with open(args.jsonl, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
    print(summarize(recs))


if __name__ == "__main__":
    main()
