"""Picture of a generated pair before / after its ground truth: docs/synth_pair.png.

python3 scripts/synth_figure.py [--seed 7]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark, synth_indoor
from lahnet_rs.plots import registration_overlay


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path("python/lahnet_rs/docs/synth_pair.png"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        synth_indoor(d, 1, overlap=(0.4, 0.7), seed=args.seed)
        pair = ThreeDMatchBenchmark(d)[0]
        src = lr.voxel_downsample(pair.source, 0.02)
        tgt = lr.voxel_downsample(pair.target, 0.02)
        title = (
            f"synthetic pair {pair.scene} {pair.j}->{pair.i}: {len(pair.source)} / "
            f"{len(pair.target)} points, overlap {pair.overlap:.2f}"
        )
        # Fragments are in camera frames (x right, y down, z depth): look from above (x-z)
        # and from the side (z-y, y pointing down the image).
        flip = src * [1, -1, 1], tgt * [1, -1, 1]
        t = pair.transform * [[1, -1, 1, 1], [-1, 1, -1, -1], [1, -1, 1, 1], [1, 1, 1, 1]]
        views = ((0, 2, "from above (x-z)"), (2, 1, "from the side (z-y)"))
        registration_overlay(*flip, t, args.out, title=title, views=views)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
