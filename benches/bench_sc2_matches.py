"""sc2 vs RANSAC time on real feature matches: every nearest feature of 5000 sampled voxels
per cloud (what `register` estimates on), from the feature cache of a `lahnet evaluate` run.

    python3 benches/bench_sc2_matches.py OUT_DIR [--threads 2] [--pairs 20]
        [--two-way] [--compat-distance D]

OUT_DIR is an evaluate output folder (its features/*.npz); the same correspondences go to
both estimators, and to sc2 with register's sampled first pass (1000 matches, stopping at a
fifth inliers; "sampled"), in the same run (inlier distance 0.1 m, RANSAC 50k cap,
confidence 0.999). "stopped": pairs the sample decided; "same": pairs where the sampled
estimate is within 1° and 2 cm of the full one.
``--two-way`` adds every target voxel's nearest source feature (``lr.two_way_matches``, up to
10 000 correspondences); ``--compat-distance`` is sc2's compatibility threshold.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import lahnet_rs as lr
from lahnet_rs.metrics import rre, rte
from lahnet_rs.rotation_search import REGISTER_SC2_SAMPLE, sampled_pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--two-way", action="store_true")
    ap.add_argument("--compat-distance", type=float)
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    sampled = sampled_pass(REGISTER_SC2_SAMPLE)
    files = sorted((Path(args.out) / "features").glob("*.npz"), key=lambda p: int(p.stem))
    rows = []
    for f in files[: args.pairs]:
        key = int(f.stem)
        with np.load(f) as z:
            sp, sf, tp, tf = z["sp"], z["sf"], z["tp"], z["tf"]
        rng = np.random.default_rng([0, key, 5000])
        si = rng.choice(len(sp), min(5000, len(sp)), replace=False)
        ti = rng.choice(len(tp), min(5000, len(tp)), replace=False)
        if args.two_way:
            c = lr.two_way_matches(sf[si], tf[ti])
        else:
            c = lr.mutual_matches(sf[si], tf[ti], mutual=False)
        c = np.stack([si[c[:, 0]], ti[c[:, 1]]], 1)
        kw = {"distance": 0.1, "compat_distance": args.compat_distance}
        lr.sc2(sp, tp, c, **kw)  # warm-up
        t = time.perf_counter()
        full = lr.sc2(sp, tp, c, **kw)
        t_sc2 = time.perf_counter() - t
        t = time.perf_counter()
        quick = lr.sc2(sp, tp, c, **kw, **sampled)
        t_quick = time.perf_counter() - t
        t = time.perf_counter()
        lr.ransac(sp, tp, c, distance=0.1, max_iterations=50_000, seed=key)
        same = (
            rre(quick.transform, full.transform) < 1 and rte(quick.transform, full.transform) < 0.02
        )
        rows.append((len(c), t_sc2, time.perf_counter() - t, t_quick, quick.sampled, same))
    k = np.array([r[0] for r in rows])
    s, r = np.array([x[1] for x in rows]), np.array([x[2] for x in rows])
    q, kept = np.array([x[3] for x in rows]), np.array([x[4] for x in rows])
    agree = np.array([x[5] for x in rows])
    print(
        f"threads={lr.get_num_threads()} pairs={len(rows)} from {args.out} "
        f"two_way={args.two_way} compat_distance={args.compat_distance}"
    )
    print(
        f"{'correspondences':>16}{'pairs':>6}{'sc2 ms':>9}{'ransac ms':>11}{'ratio':>8}"
        f"{'sampled ms':>12}{'ratio':>8}{'stopped':>9}{'same':>6}"
    )
    for lo, hi in ((0, 2500), (2500, 4999), (4999, 5001), (5001, 10001)):
        m = (k >= lo) & (k < hi)
        if m.any():
            print(
                f"{f'{lo}-{hi - 1}':>16}{int(m.sum()):>6}{1e3 * np.median(s[m]):>9.1f}"
                f"{1e3 * np.median(r[m]):>11.1f}{np.median(s[m]) / np.median(r[m]):>7.1f}x"
                f"{1e3 * np.median(q[m]):>12.1f}{np.median(q[m]) / np.median(r[m]):>7.1f}x"
                f"{int(kept[m].sum()):>9}{int(agree[m].sum()):>6}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
