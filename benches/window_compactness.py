"""Window compactness of every partition scheme on the real 3DMatch fragments.

    python3 benches/window_compactness.py [--shared ../shared] [--markdown]

For each fragment in shared/data/real (7-scenes-redkitchen, 3DMatch test split), voxelised
at 2.5 cm and 5 cm, and each window size 128, 64, 32: the mean over windows of the RMS
distance of a window's points to its centroid, in cm (lower is more compact). Columns:
every scheme; the paper's scheme with a single round (no vote); the paper's voted hash
with ties inside a bin left to a shuffled input order instead of the Hilbert tie key (what
a literal implementation gives); and random windows, the floor of locality. The table in
docs/windows.md is this script's output.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import lahnet_rs as lr

FRAGMENTS = ("cloud_bin_0.ply", "cloud_bin_1.ply", "cloud_bin_4.ply")


def windows_from_order(order: np.ndarray, m: int, label: str) -> lr.Windows:
    n = len(order)
    w = -(-n // m)
    index = np.full(w * m, -1, dtype=np.int64)
    index[:n] = order
    index = index.reshape(w, m)
    return lr.Windows(order, index, index >= 0, np.zeros(n, np.int64), label)


def shuffled_ties(vox: np.ndarray, m: int, seed: int) -> lr.Windows:
    """The paper's voted bins, sorted stably after a shuffle: ties in input order."""
    perm = np.random.default_rng(seed).permutation(len(vox))
    bins = lr.partition(vox, m, scheme="paper", seed=seed).hashes
    return windows_from_order(perm[np.argsort(bins[perm], kind="stable")], m, "paper-shuffled")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[2] / "shared"))
    ap.add_argument("--markdown", action="store_true", help="print a Markdown table")
    ap.add_argument("--out", default="results/window_compactness.json")
    args = ap.parse_args()
    root = Path(args.shared) / "data" / "real" / "3dmatch_7-scenes-redkitchen"
    if not root.is_dir():
        print(f"no real fragments at {root}", file=sys.stderr)
        return 1
    clouds = {name: lr.read_points(root / name) for name in FRAGMENTS}
    # (label, partition arguments); "random" is a shuffled order, the no-locality floor.
    variants = {s: {"scheme": s} for s in lr.SCHEMES}
    variants["paper l=1"] = {"scheme": "paper", "rounds": 1}
    schemes = [*variants, "paper, input-order ties", "random"]
    rows = []
    for voxel in (0.025, 0.05):
        for m in (128, 64, 32):
            radius: dict[str, list[float]] = {s: [] for s in schemes}
            sizes = []
            for pts in clouds.values():
                vox = lr.voxel_downsample(pts, voxel)
                sizes.append(len(vox))
                for s in schemes:
                    if s == "random":
                        order = np.random.default_rng(0).permutation(len(vox))
                        win = windows_from_order(order, m, "random")
                    elif s.startswith("paper, input"):
                        win = shuffled_ties(vox, m, 0)
                    else:
                        win = lr.partition(vox, m, seed=0, **variants[s])
                    radius[s].append(100 * float(win.rms_radius(vox).mean()))
            rows.append(
                {
                    "voxel": voxel,
                    "window": m,
                    "points": sizes,
                    "rms_cm": {s: float(np.mean(v)) for s, v in radius.items()},
                }
            )
    if args.markdown:
        print("| voxel | window | points/fragment | " + " | ".join(schemes) + " |")
        print("|---|---|---|" + "---|" * len(schemes))
        for r in rows:
            best = min(lr.SCHEMES, key=lambda s: r["rms_cm"][s])
            cells = [
                f"**{r['rms_cm'][s]:.1f}**" if s == best else f"{r['rms_cm'][s]:.1f}"
                for s in schemes
            ]
            pts = "/".join(str(p) for p in r["points"])
            head = f"| {r['voxel'] * 100:g} cm | {r['window']} | {pts} | "
            print(head + " | ".join(cells) + " |")
    else:
        print(f"{'voxel':>6} {'window':>6}  " + "".join(f"{s:>13}" for s in schemes))
        for r in rows:
            print(
                f"{r['voxel'] * 100:>4g}cm {r['window']:>6}  "
                + "".join(f"{r['rms_cm'][s]:>13.1f}" for s in schemes)
            )
    wins = {
        s: sum(min(lr.SCHEMES, key=lambda k: r["rms_cm"][k]) == s for r in rows) for s in lr.SCHEMES
    }
    print(f"\nmost compact (of {len(rows)} settings): {wins}; default: {lr.DEFAULT_SCHEME}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"when": time.strftime("%Y-%m-%d"), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
