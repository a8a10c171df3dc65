"""Calibrates ``Registration.reliable`` on `lahnet evaluate` outputs (per-pair JSON with the
estimator's inlier count and fitness): for each candidate (minimum inliers, minimum
inlier ratio), the share of failed pairs it flags and the share of good pairs it flags.

    python3 scripts/calibrate_verdict.py OUT_DIR [OUT_DIR ...] [--points 5000]

Prints the grid's best rows (most failures flagged with at most 5 % of good pairs
flagged) and the rates of the thresholds the library ships (lahnet_rs.pipeline) for the
kind of correspondences the runs used (``--matching all|mutual``, evaluate's
``--estimate-on``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lahnet_rs.pipeline import VERDICT_THRESHOLDS


def load(dirs: list[str], points: str) -> list[tuple[int, float, bool]]:
    rows = []
    for d in dirs:
        settings = Path(d) / "settings.json"
        conf = json.loads(settings.read_text()) if settings.is_file() else {}
        if conf.get("config", conf).get("estimate_on") in ("top", "both"):
            # register estimates on one nearest feature per point: a fitness over k of
            # them per point (or two-way matches) is not the ratio the verdict reads
            raise SystemExit(f"{d}: estimated on --estimate-on top/both; rerun with all/mutual")
        for f in sorted((Path(d) / "pairs").glob("*.json")):
            r = json.loads(f.read_text())["n"].get(points)
            if r is None or "est_inliers" not in r:
                continue
            rows.append((int(r["est_inliers"]), float(r["est_fitness"]), bool(r["success"])))
    if not rows:
        raise SystemExit(f"no per-pair results with estimator inliers at {points} points")
    return rows


def rates(rows: list[tuple[int, float, bool]], k: int, ratio: float) -> tuple[float, float]:
    flagged = [(n < k or f < ratio, ok) for n, f, ok in rows]
    bad = [fl for fl, ok in flagged if not ok]
    good = [fl for fl, ok in flagged if ok]
    return (sum(bad) / max(len(bad), 1), sum(good) / max(len(good), 1))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("dirs", nargs="+")
    p.add_argument("--points", default="5000")
    p.add_argument(
        "--matching",
        choices=sorted(VERDICT_THRESHOLDS),
        default="all",
        help="the kind of correspondences the runs estimated on (--estimate-on)",
    )
    args = p.parse_args()
    rows = load(args.dirs, args.points)
    n_bad = sum(not ok for *_, ok in rows)
    print(f"{len(rows)} pairs, {n_bad} failed, {len(rows) - n_bad} registered")
    grid = []
    for k in (3, 5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 150, 200, 300):
        for ratio in (0.0, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1):
            caught, false_alarm = rates(rows, k, ratio)
            grid.append((caught, -false_alarm, k, ratio, false_alarm))
    grid.sort(reverse=True)
    print("| min inliers | min ratio | failed pairs flagged | good pairs flagged |")
    print("|---|---|---|---|")
    for caught, _, k, ratio, fa in [g for g in grid if g[4] <= 0.05][:10]:
        print(f"| {k} | {ratio:.2f} | {100 * caught:.1f} % | {100 * fa:.1f} % |")
    k, ratio = VERDICT_THRESHOLDS[args.matching]
    caught, fa = rates(rows, k, ratio)
    print(
        f"shipped thresholds, {args.matching} (inliers >= {k}, ratio >= {ratio}): "
        f"{100 * caught:.1f} % of failed pairs flagged, {100 * fa:.1f} % of good pairs flagged"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
