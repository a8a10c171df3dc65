"""The ``lahnet`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from . import __version__
from .data.synthetic import synthetic_room
from .geometry import DEFAULT_SCHEME, SCHEMES, partition, voxel_downsample
from .threads import get_num_threads, set_num_threads


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def demo(args: argparse.Namespace) -> int:
    """Voxelise a generated room and partition it into windows with every scheme."""
    pts = synthetic_room(args.points, seed=args.seed)
    print(
        f"lahnet {__version__} demo: synthetic room (seed {args.seed}), {len(pts)} points, "
        f"{get_num_threads()} threads"
    )
    t = time.perf_counter()
    voxels = voxel_downsample(pts, args.voxel_size)
    print(
        f"voxel_downsample({args.voxel_size} m): {len(pts)} -> {len(voxels)} voxels "
        f"in {_ms(t):.1f} ms"
    )
    print(
        f"partition into windows of {args.window_size} points "
        f"(RMS radius: distance of a window's points to its centroid):"
    )
    print(f"  {'scheme':<22}{'windows':>8}{'RMS radius (cm)':>17}{'time (ms)':>11}")
    for scheme in SCHEMES:
        t = time.perf_counter()
        win = partition(voxels, args.window_size, scheme=scheme, seed=args.seed)
        elapsed = _ms(t)
        radius = 100 * float(np.mean(win.rms_radius(voxels)))
        label = f"{scheme} (default)" if scheme == DEFAULT_SCHEME else scheme
        print(f"  {label:<22}{win.num_windows:>8}{radius:>17.1f}{elapsed:>11.1f}")
    print("registration needs the LAHNet network, which this version does not ship yet.")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lahnet", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lahnet {__version__}")
    parser.add_argument(
        "--threads",
        type=int,
        default=0,
        help="threads of the Rust core (0 = RAYON_NUM_THREADS or all CPUs)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="run the pipeline on a generated scene")
    p.add_argument("--points", type=int, default=200_000, help="points in the generated room")
    p.add_argument("--voxel-size", type=float, default=0.025, help="voxel size (m)")
    p.add_argument("--window-size", type=int, default=128, help="points per window")
    p.add_argument("--seed", type=int, default=0, help="seed of the scene and the hashes")
    p.set_defaults(func=demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        set_num_threads(args.threads)
        return args.func(args)
    except (ValueError, TypeError, OSError) as e:
        print(f"lahnet: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lahnet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
