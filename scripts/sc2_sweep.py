"""Registration recall of sc2 settings on the features an evaluation has cached.

Run ``lahnet evaluate ... --out OUT`` first (any estimator: its ``OUT/features`` cache is
what this reads), then::

    python3 scripts/sc2_sweep.py OUT [--variants base,cd075,...] [--threads 1]

Each pair is sampled as ``lahnet evaluate`` samples it (5000 points, the same seeds), the
correspondences are every sampled source point's nearest target feature (``--estimate-on
all``) unless a variant says otherwise, and every variant's RR is printed over the same
pairs (j - i > 1, RMSE <= 0.2 m), with the pairs it wins and loses against ``base``. Used
to choose sc2's settings on dev-train (docs/estimation.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import lahnet_rs as lr
from lahnet_rs.evaluate import EvalConfig, _sampled, benchmark_pairs, top_k
from lahnet_rs.metrics import rmse_3dmatch
from lahnet_rs.rotation_search import REGISTER_SC2_SAMPLE, sampled_pass

# name -> (correspondence mode, sc2 keyword overrides); distances in metres at 5 cm voxels.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "base": ("all", {}),
    # lahnet evaluate's sc2 estimate with free_space_rivals: runner-ups judged by free space
    "judged": ("all", {"judged": True}),
    "ransac-mutual": ("mutual", {"estimator": "ransac"}),
    "cd05": ("all", {"compat_distance": 0.05}),
    "cd075": ("all", {"compat_distance": 0.075}),
    "cd15": ("all", {"compat_distance": 0.15}),
    "nms05": ("all", {"nms_radius": 0.05}),
    "sr05": ("all", {"seed_ratio": 0.5}),
    "k40": ("all", {"k1": 40, "k2": 30}),
    "k20": ("all", {"k1": 20, "k2": 10}),
    "pi20": ("all", {"power_iterations": 20}),
    "cd03": ("all", {"compat_distance": 0.03}),
    "cd04": ("all", {"compat_distance": 0.04}),
    "cd06": ("all", {"compat_distance": 0.06}),
    "cd05k40": ("all", {"compat_distance": 0.05, "k1": 40, "k2": 30}),
    "cd05k60": ("all", {"compat_distance": 0.05, "k1": 60, "k2": 40}),
    "cd05both": ("both", {"compat_distance": 0.05}),
    "top2": ("top2", {}),
    "both": ("both", {}),
    "judged-both": ("both", {"judged": True}),
    # lahnet evaluate's estimate with --estimate-on top
    "judged-top": ("top", {"judged": True}),
    "pick": ("pick", {}),
    # register's shortcut estimate: a first pass on 1000 matches, kept at a fifth inliers
    "sampled": ("all", sampled_pass(REGISTER_SC2_SAMPLE)),
    "sampled10": ("all", {"sample": 1000, "sample_inliers": 100}),
}


def variant(name: str) -> tuple[str, dict[str, Any]]:
    """A named variant, or ``[judged-][b|m]topK``: the K nearest target features of every
    sampled source point (``b``: and the K nearest source features of every target point;
    ``m``: only pairs in both), judged as lahnet evaluate's sc2 estimate with rivals."""
    if name in VARIANTS:
        return VARIANTS[name]
    judged, _, top = name.rpartition("-")
    base = top.removeprefix("b").removeprefix("m")
    digits = base.removeprefix("top")
    if base.startswith("top") and digits.isdigit() and judged in ("", "judged"):
        return top, {"judged": True} if judged else {}
    raise SystemExit(f"unknown variant {name!r} (have {', '.join(VARIANTS)}, [judged-][b|m]topK)")


def correspondences(sf: np.ndarray, tf: np.ndarray, mode: str) -> np.ndarray:
    if mode == "mutual":
        return lr.mutual_matches(sf, tf, mutual=True)
    if mode == "all":
        return lr.mutual_matches(sf, tf, mutual=False)
    if mode == "both":
        return lr.two_way_matches(sf, tf)
    if mode == "top":  # lahnet evaluate --estimate-on top: top_k(n) nearest per point
        return lr.top_k_matches(sf, tf, top_k(len(sf)))
    if mode.startswith("top"):  # the k nearest target features of every source point
        return lr.top_k_matches(sf, tf, int(mode[3:]))
    if mode[:4] in ("btop", "mtop"):
        k = int(mode[4:])
        fwd, bwd = lr.top_k_matches(sf, tf, k), lr.top_k_matches(tf, sf, k)[:, ::-1]
        if mode[0] == "b":  # topK in both directions, each pair once
            return np.unique(np.concatenate([fwd, bwd]), axis=0)
        key = len(tf) + 1  # m: pairs each within the other's K nearest
        both = np.intersect1d(fwd[:, 0] * key + fwd[:, 1], bwd[:, 0] * key + bwd[:, 1])
        return np.stack([both // key, both % key], 1).astype(np.int64)
    raise ValueError(mode)


def estimate(
    sp: np.ndarray,
    tp: np.ndarray,
    corr: np.ndarray,
    mode_kw: dict[str, Any],
    distance: float,
    seed: int,
) -> np.ndarray:
    kw = dict(mode_kw)
    if kw.pop("judged", False):
        from lahnet_rs.evaluate import _judged_sc2

        return _judged_sc2(sp, tp, corr, distance, kw.get("compat_distance")).transform
    if kw.pop("estimator", "sc2") == "ransac":
        return lr.ransac(
            sp, tp, corr, distance=distance, max_iterations=50_000, seed=seed
        ).transform
    return lr.sc2(sp, tp, corr, distance=distance, **kw).transform


def pick(sp, tp, c_all, c_mut, distance: float, seed: int) -> np.ndarray:
    """sc2 on every nearest feature and RANSAC on the mutual ones; the transform with more
    inliers (residual < distance) among every nearest feature."""
    from lahnet_rs.evaluate import residuals

    ts = lr.sc2(sp, tp, c_all, distance=distance).transform
    if len(c_mut) < 3:
        return ts
    tr = lr.ransac(sp, tp, c_mut, distance=distance, max_iterations=50_000, seed=seed).transform
    n_s = int((residuals(sp, tp, c_all, ts) < distance).sum())
    n_r = int((residuals(sp, tp, c_all, tr) < distance).sum())
    return tr if n_r > n_s else ts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="an evaluation's --out folder (with features/ and settings.json)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--num-points", type=int, default=5000)
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    settings = json.loads((Path(args.out) / "settings.json").read_text())
    conf = settings.get("config", settings)
    names_kept = (
        "benchmark",
        "split",
        "data_root",
        "benchmarks_dir",
        "voxel_size",
        "ransac_distance",
        "seed",
    )
    keep = {k: conf[k] for k in names_kept}
    # Only the pair list is read: method="fpfh" keeps EvalConfig from resolving a model.
    cfg = EvalConfig(**keep, method="fpfh", out=args.out)
    pairs = benchmark_pairs(cfg)
    names = args.variants.split(",")
    ok: dict[str, list[bool]] = {v: [] for v in names}
    secs = {v: 0.0 for v in names}
    n = args.num_points
    for pair in pairs:
        if pair.j - pair.i <= 1:
            continue
        with np.load(Path(args.out) / "features" / f"{pair.key}.npz") as z:
            sp, sf, tp, tf = z["sp"], z["sf"], z["tp"], z["tf"]
        rng = np.random.default_rng([cfg.seed, pair.key, n])
        si = rng.choice(len(sp), min(n, len(sp)), replace=False)
        ti = rng.choice(len(tp), min(n, len(tp)), replace=False)
        for v in names:
            mode, kw = variant(v)
            modes = ("all", "mutual") if mode == "pick" else (mode,)
            cs = [_sampled(correspondences(sf[si], tf[ti], m), si, ti) for m in modes]
            d, seed = float(cfg.ransac_distance), cfg.seed + pair.key
            t0 = time.perf_counter()
            if mode == "pick":
                t = pick(sp, tp, cs[0], cs[1], d, seed)
            else:
                t = estimate(sp, tp, cs[0], kw, d, seed)
            secs[v] += time.perf_counter() - t0
            ok[v].append(rmse_3dmatch(t, pair.transform, pair.info) <= 0.2)
    base = np.asarray(ok[names[0]])
    print(f"{cfg.benchmark} {cfg.split} pairs={len(base)} (wins/losses against {names[0]})")
    for v in names:
        a = np.asarray(ok[v])
        print(
            f"{v:>14} RR {100 * a.mean():5.1f}  +{int((a & ~base).sum())} "
            f"-{int((~a & base).sum())}  {1000 * secs[v] / len(a):6.1f} ms/pair"
        )


if __name__ == "__main__":
    main()
