"""Matching, 3D search and RANSAC against the usual references, in one run.

    python3 benches/bench_estimation.py [--shared ../shared] [--threads 0] [--pairs 60]

* ``mutual_matches`` (5000 and 20000 features of 32 dims) vs ``torch.cdist`` + argmin and
  faiss-cpu ``IndexFlatL2`` (one search per direction);
* 3D nearest neighbour (k = 1) of a real fragment's points in another (about 250k each)
  vs scipy ``cKDTree`` and pykdtree (tree build included for every library);
* ``ransac`` vs Open3D's ``registration_ransac_based_on_correspondence`` on contaminated
  real pairs: the same correspondences, distance 5 cm, 50k iteration cap, confidence
  0.999, ransac_n = 3 and the same 0.9 edge-length check; success = RRE < 5 deg and
  RTE < 10 cm against the ground truth.

Missing optional references are skipped. Times are best of several runs (RANSAC: total
over all pairs). Writes results/bench_estimation.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import lahnet_rs as lr
from lahnet_rs.metrics import rre, rte


def optional(name: str):
    return importlib.import_module(name) if importlib.util.find_spec(name) else None


def best(fn, repeats: int = 3) -> float:
    fn()
    out = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t)
    return out


def ratio(ref: float, ours: float) -> str:
    return f"{ref / ours:6.1f}x" if math.isfinite(ref) else "     -"


def bench_matching(rows: list, torch, faiss) -> None:
    print("\nmutual_matches, 32-d unit features; ms, ratio = reference / lahnet")
    print("(mutual: both directions; nearest: mutual=False, every source row's nearest target)")
    print(f"{'N x M':>13}{'kind':>8}{'lahnet':>9}{'faiss':>9}{'ratio':>8}{'torch':>9}{'ratio':>8}")
    rng = np.random.default_rng(0)
    for n in (5000, 20000):
        a = rng.normal(size=(n, 32)).astype(np.float32)
        b = rng.normal(size=(n, 32)).astype(np.float32)
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        reps = 10 if n <= 5000 else 2
        for mutual in (True, False):
            t_lr = best(lambda a=a, b=b, m=mutual: lr.mutual_matches(a, b, mutual=m), reps)
            t_fa = t_th = math.nan
            if faiss:

                def fa(a=a, b=b, m=mutual):
                    ia = faiss.IndexFlatL2(32)
                    ia.add(b)
                    fwd = ia.search(a, 1)[1][:, 0]
                    if not m:
                        return fwd
                    ib = faiss.IndexFlatL2(32)
                    ib.add(a)
                    bwd = ib.search(b, 1)[1][:, 0]
                    return np.flatnonzero(bwd[fwd] == np.arange(len(a)))

                t_fa = best(fa, reps)
            if torch:
                ta, tb = torch.from_numpy(a), torch.from_numpy(b)

                def th(a=ta, b=tb, m=mutual):
                    d = torch.cdist(a, b)
                    fwd = d.argmin(1)
                    if not m:
                        return fwd
                    return torch.nonzero(d.argmin(0)[fwd] == torch.arange(len(a)))

                t_th = best(th, reps)
            kind = "mutual" if mutual else "nearest"
            rows.append(
                {
                    "op": "mutual_matches" if mutual else "nearest_matches",
                    "n": n,
                    "lahnet_s": t_lr,
                    "faiss_s": t_fa,
                    "torch_s": t_th,
                }
            )
            print(
                f"{f'{n}x{n}':>13}{kind:>8}{t_lr * 1e3:>9.1f}{t_fa * 1e3:>9.1f}"
                f"{ratio(t_fa, t_lr)}{t_th * 1e3:>9.1f}{ratio(t_th, t_lr)}"
            )


def bench_knn(rows: list, clouds: list, scipy_spatial, pykdtree) -> None:
    pts, qs = clouds[0], clouds[1]
    print(f"\n3D nearest neighbour, {len(pts)} points, {len(qs)} queries (build + query); ms")
    print(f"{'lahnet':>9}{'cKDTree':>9}{'ratio':>8}{'pykdtree':>10}{'ratio':>8}")
    t_lr = best(lambda: lr.knn(pts, qs, 1))
    t_ck = t_pk = math.nan
    if scipy_spatial:
        t_ck = best(lambda: scipy_spatial.cKDTree(pts).query(qs, k=1, workers=-1))
    if pykdtree:
        from pykdtree.kdtree import KDTree

        t_pk = best(lambda: KDTree(pts).query(qs, k=1))
    rows.append(
        {
            "op": "knn",
            "n": len(pts),
            "q": len(qs),
            "lahnet_s": t_lr,
            "ckdtree_s": t_ck,
            "pykdtree_s": t_pk,
        }
    )
    print(
        f"{t_lr * 1e3:>9.1f}{t_ck * 1e3:>9.1f}{ratio(t_ck, t_lr)}{t_pk * 1e3:>10.1f}"
        f"{ratio(t_pk, t_lr)}"
    )


def contaminated_pairs(root: Path, count: int, shares=(0.7, 0.8, 0.9, 0.95)):
    """(src, tgt, corr, gt, label) instances: GT correspondences of the real pairs at
    2.5 cm, mixed with random pairs at several outlier shares, 5000 in all."""
    recs = lr.read_gt_log(root / "gt_pairs.log")
    seeds = range(math.ceil(count / (len(recs) * len(shares))))
    vox = {
        i: lr.voxel_downsample(lr.read_points(root / f"cloud_bin_{i}.ply"), 0.025)
        for i in (0, 1, 4)
    }
    for rec in recs:
        src, tgt = vox[rec.source], vox[rec.target]
        moved = src.astype(np.float64) @ rec.matrix[:3, :3].T + rec.matrix[:3, 3]
        d, j = lr.knn(tgt, moved.astype(np.float32), 1)
        good = np.flatnonzero(d[:, 0] < 0.02)
        for share in shares:
            for seed in seeds:
                rng = np.random.default_rng(seed)
                n_in = round(5000 * (1 - share))
                inl = rng.choice(good, n_in, replace=False)
                out = np.stack(
                    [
                        rng.integers(0, len(src), 5000 - n_in),
                        rng.integers(0, len(tgt), 5000 - n_in),
                    ],
                    axis=1,
                )
                corr = np.concatenate([np.stack([inl, j[inl, 0]], 1), out])
                yield src, tgt, corr[rng.permutation(5000)], rec.matrix, share


def bench_ransac(rows: list, root: Path, count: int, o3d) -> None:
    cases = list(contaminated_pairs(root, count))
    print(
        f"\nransac on {len(cases)} contaminated real pairs (5000 correspondences, 5 cm, "
        "50k cap, 0.999)"
    )
    print(
        f"{'outliers':>9}{'pairs':>6}{'lahnet ok':>10}{'ms/pair':>9}{'open3d ok':>10}"
        f"{'ms/pair':>9}{'ratio':>8}"
    )
    reg = o3d.pipelines.registration if o3d else None
    by_share: dict[float, dict[str, list]] = {}
    for src, tgt, corr, gt, share in cases:
        rec = by_share.setdefault(share, {"lr": [], "lr_t": [], "o3": [], "o3_t": []})
        t = time.perf_counter()
        res = lr.ransac(src, tgt, corr, distance=0.05, max_iterations=50_000, confidence=0.999)
        rec["lr_t"].append(time.perf_counter() - t)
        rec["lr"].append(rre(res.transform, gt) < 5 and rte(res.transform, gt) < 0.1)
        if reg:
            ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src.astype(np.float64)))
            pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt.astype(np.float64)))
            c = o3d.utility.Vector2iVector(corr.astype(np.int32))
            t = time.perf_counter()
            out = reg.registration_ransac_based_on_correspondence(
                ps,
                pt,
                c,
                0.05,
                reg.TransformationEstimationPointToPoint(False),
                3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9)],
                reg.RANSACConvergenceCriteria(50_000, 0.999),
            )
            rec["o3_t"].append(time.perf_counter() - t)
            rec["o3"].append(rre(out.transformation, gt) < 5 and rte(out.transformation, gt) < 0.1)
    for share, rec in sorted(by_share.items()):
        n = len(rec["lr"])
        t_lr, t_o3 = np.mean(rec["lr_t"]), np.mean(rec["o3_t"]) if rec["o3_t"] else math.nan
        o3_ok = f"{sum(rec['o3'])}/{n}" if rec["o3"] else "-"
        rows.append(
            {
                "op": "ransac",
                "outliers": share,
                "pairs": n,
                "lahnet_success": sum(rec["lr"]),
                "lahnet_s": t_lr,
                "open3d_success": sum(rec["o3"]),
                "open3d_s": t_o3,
            }
        )
        print(
            f"{share:>9.0%}{n:>6}{str(sum(rec['lr'])) + '/' + str(n):>10}"
            f"{t_lr * 1e3:>9.1f}{o3_ok:>10}{t_o3 * 1e3:>9.1f}{ratio(t_o3, t_lr)}"
        )


def bench_sc2(rows: list, root: Path, count: int) -> None:
    """sc2 (full, and with register's sampled first pass: 1000 matches, a fifth inliers) vs
    our RANSAC (50k cap) on the same contaminated real pairs, 70-99 % outliers."""
    from lahnet_rs.rotation_search import REGISTER_SC2_SAMPLE, sampled_pass

    sampled = sampled_pass(REGISTER_SC2_SAMPLE)
    cases = list(contaminated_pairs(root, count, shares=(0.7, 0.8, 0.9, 0.95, 0.97, 0.99)))
    print(f"\nsc2 vs ransac on {len(cases)} contaminated real pairs (5000 correspondences)")
    print(
        f"{'outliers':>9}{'pairs':>6}{'sc2 ok':>8}{'ms/pair':>9}{'sampled ok':>11}{'ms/pair':>9}"
        f"{'ransac ok':>10}{'ms/pair':>9}"
    )
    by: dict[float, dict[str, list]] = {}
    for src, tgt, corr, gt, share in cases:
        rec = by.setdefault(share, {k: [] for k in ("sc2", "sc2_t", "sm", "sm_t", "ra", "ra_t")})
        for key, fn, kw in (
            ("sc2", lr.sc2, {}),
            ("sm", lr.sc2, sampled),
            ("ra", lr.ransac, {"max_iterations": 50_000}),
        ):
            t = time.perf_counter()
            res = fn(src, tgt, corr, distance=0.05, **kw)
            rec[key + "_t"].append(time.perf_counter() - t)
            rec[key].append(rre(res.transform, gt) < 5 and rte(res.transform, gt) < 0.1)
    for share, rec in sorted(by.items()):
        n = len(rec["sc2"])
        rows.append(
            {
                "op": "sc2",
                "outliers": share,
                "pairs": n,
                "sc2_success": sum(rec["sc2"]),
                "sc2_s": float(np.mean(rec["sc2_t"])),
                "sc2_sampled_success": sum(rec["sm"]),
                "sc2_sampled_s": float(np.mean(rec["sm_t"])),
                "ransac_success": sum(rec["ra"]),
                "ransac_s": float(np.mean(rec["ra_t"])),
            }
        )
        print(
            f"{share:>9.0%}{n:>6}{sum(rec['sc2']):>5}/{n:<2}{np.mean(rec['sc2_t']) * 1e3:>9.1f}"
            f"{sum(rec['sm']):>8}/{n:<2}{np.mean(rec['sm_t']) * 1e3:>9.1f}"
            f"{sum(rec['ra']):>7}/{n:<2}{np.mean(rec['ra_t']) * 1e3:>9.1f}"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[2] / "shared"))
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--pairs", type=int, default=60, help="contaminated RANSAC instances")
    ap.add_argument("--out", default="results/bench_estimation.json")
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    threads = lr.get_num_threads()
    torch, faiss, o3d = optional("torch"), optional("faiss"), optional("open3d")
    scipy_spatial, pykdtree = optional("scipy.spatial"), optional("pykdtree")
    if torch:
        torch.set_num_threads(threads)
    if faiss:
        faiss.omp_set_num_threads(threads)
    print(
        f"threads={threads} lahnet={lr.__version__} torch={getattr(torch, '__version__', None)}"
        f" faiss={getattr(faiss, '__version__', None)} open3d={getattr(o3d, '__version__', None)}"
    )
    rows: list = []
    bench_matching(rows, torch, faiss)
    root = Path(args.shared) / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    if root.is_dir():
        clouds = [lr.read_points(root / f"cloud_bin_{i}.ply") for i in (0, 1)]
        bench_knn(rows, clouds, scipy_spatial, pykdtree)
        bench_ransac(rows, root, args.pairs, o3d)
        bench_sc2(rows, root, args.pairs)
    else:
        print(f"\nno real fragments at {root}: 3D search and RANSAC benchmarks skipped")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threads": threads, "rows": rows}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
