"""`lr.register` on real pairs that need the rotation search, by yaw candidates and sides.

    python3 benches/bench_searched_pairs.py [--split dev-val] [--benchmark 3DMatch]
                                            [--pairs 16] [--threads 2] [--weights W]

The first ``--pairs`` pairs (j - i > 1) of the dev scene's split that the shortcut does not
keep (each is registered one-sided with the grid first; a kept pair is skipped). For each:
wall time of ``lr.register`` one-sided with the grid, with the wall prior's yaws
(``yaw_candidates="walls"``) and with the grid staged (``"staged"``: the grid yaws nearest
the prior's first), then two-sided with the backward direction always searched (as before
``CONFIDENT_FORWARD``), without and with the backward search's reuse of the forward one's
descriptions (both with the grid), then two-sided with the backward only below
``CONFIDENT_FORWARD``: grid, walls, staged with the full sc2 everywhere (``sc2_sample=0``)
and staged (the default: sampled sc2 in the shortcut and the first stage); success
against the ground truth (the benchmark's RMSE <= 0.2 m). Bundled weights unless
``--weights``, model loaded once, one run per cell, all in one process. Needs ../shared
(the dev scene).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

GRID = {"yaw_candidates": "grid"}
VARIANTS = {
    "grid one-sided": {"two_sided": False, **GRID},
    "walls one-sided": {"two_sided": False, "yaw_candidates": "walls"},
    "staged one-sided": {"two_sided": False, "yaw_candidates": "staged"},
    "always back, no reuse": GRID,
    "always back": GRID,
    "grid two-sided": GRID,
    "walls two-sided": {"yaw_candidates": "walls"},
    "staged two-sided, full sc2": {"yaw_candidates": "staged", "sc2_sample": 0},
    "staged two-sided": {"yaw_candidates": "staged"},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="dev-val", choices=("dev-train", "dev-val"))
    ap.add_argument("--benchmark", default="3DMatch", choices=("3DMatch", "3DLoMatch"))
    ap.add_argument("--pairs", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", default="default", help="a model path (default: bundled)")
    args = ap.parse_args()
    import torch

    import lahnet_rs as lr
    import lahnet_rs.pipeline as pl
    import lahnet_rs.rotation_search as rs
    from lahnet_rs.evaluate import EvalConfig, benchmark_pairs
    from lahnet_rs.metrics import rmse_3dmatch
    from lahnet_rs.pipeline import resolve_model

    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    cfg = EvalConfig(split=args.split, benchmark=args.benchmark, method="fpfh", out="unused")
    model = resolve_model(args.weights)
    reuse, confident = rs._matching, pl.CONFIDENT_FORWARD
    times: dict[str, list[float]] = {k: [] for k in VARIANTS}
    ok: dict[str, int] = dict.fromkeys(VARIANTS, 0)
    print(f"{args.split} {args.benchmark}, {args.threads} threads; seconds per pair")
    print("key  " + "  ".join(f"{k:>22}" for k in VARIANTS))
    for pair in benchmark_pairs(cfg):
        if pair.j - pair.i <= 1 or len(times["grid one-sided"]) == args.pairs:
            continue
        src, tgt = pair.load()
        if lr.register(src, tgt, model=model, two_sided=False).search_shortcut:
            continue
        cells = []
        for name, kw in VARIANTS.items():
            rs._matching = (lambda cloud, v, known: None) if "no reuse" in name else reuse
            pl.CONFIDENT_FORWARD = 2.0 if "always" in name else confident
            t0 = time.perf_counter()
            reg = lr.register(src, tgt, model=model, **kw)
            times[name].append(time.perf_counter() - t0)
            right = rmse_3dmatch(reg.transform, pair.transform, pair.info) <= 0.2
            ok[name] += bool(right)
            cells.append(f"{times[name][-1]:>20.3f} {'y' if right else 'n'}")
        rs._matching, pl.CONFIDENT_FORWARD = reuse, confident
        print(f"{pair.key:<5}" + "  ".join(cells), flush=True)
    print(f"median of {len(times['grid one-sided'])} pairs (registered):")
    for name, ts in times.items():
        print(
            f"  {name:<26} {np.median(ts):.3f} s (min {min(ts):.3f}, max {max(ts):.3f}); {ok[name]}"
        )


if __name__ == "__main__":
    main()
