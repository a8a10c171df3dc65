"""lahnet: register 3D point clouds with learned LAHNet descriptors (demo, synth, register,
evaluate, train, docs)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from ._torch import HINT
from .data.synthetic import synthetic_room
from .geometry import DEFAULT_SCHEME, SCHEMES, partition, voxel_downsample
from .ransac import ESTIMATORS
from .rotation_search import (
    DEFAULT_GRIDS,
    DEFAULT_REORIENT,
    DEFAULT_ROTATION_SEARCH,
    DEFAULT_SCORER,
    DEFAULT_YAW_CANDIDATES,
    GRIDS,
    REGISTER_SC2_SAMPLE,
    SCORERS,
    YAW_CANDIDATES,
)
from .threads import get_num_threads, set_num_threads


def _print_matrix(title: str, m: np.ndarray, width: int, digits: int) -> None:
    print(title)
    for row in m:
        print("  " + " ".join(f"{v:{width}.{digits}f}" for v in row))


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def demo(args: argparse.Namespace) -> int:
    """Register a generated pair with the bundled weights; print the error against its truth."""
    import tempfile

    from .data.synthetic import synth_indoor
    from .data.threedmatch import ThreeDMatchBenchmark
    from .metrics import rre, rte
    from .pipeline import register

    if args.windows:
        return windows_demo(args)
    print(f"lahnet {__version__} demo: {get_num_threads()} threads")
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        # As the benchmarks of docs/RESULTS.md (2 cm fragments), five views of one room.
        synth_indoor(tmp, 1, overlap=(0.4, 1.0), seed=args.seed, grid=0.02, fragments_per_scene=5)
        pair = ThreeDMatchBenchmark(tmp)[0]
        src, tgt, gt = pair.source, pair.target, pair.transform
    print(
        f"generated a synthetic indoor pair (seed {args.seed}): {len(src)} and {len(tgt)} "
        f"points, overlap {pair.overlap:.2f}, in {time.perf_counter() - t:.1f} s"
    )
    net, load_s = _load_model(args.weights, None)
    reg = register(src, tgt, model=net, voxel_size=args.voxel_size, seed=args.seed, refine=True)
    rot, trans = rre(reg.transform, gt), rte(reg.transform, gt)
    _print_matrix("estimated transform (source -> target):", reg.transform, 10, 4)
    print(
        f"error against the ground truth: rotation {rot:.2f} deg, translation "
        f"{100 * trans:.1f} cm -> {'correct' if rot < 5 and trans < 0.1 else 'WRONG'} "
        "(RRE < 5 deg, RTE < 10 cm)"
    )
    print(
        f"{len(reg.correspondences)} correspondences, inlier ratio {reg.inlier_ratio:.3f}; "
        + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in reg.timings.items())
        + f" (model loaded before, in {1e3 * load_s:.0f} ms)"
    )
    print(
        "the library's own verdict (without the ground truth): "
        + ("reliable" if reg.reliable else "UNRELIABLE: " + "; ".join(reg.reasons))
    )
    return 0


def windows_demo(args: argparse.Namespace) -> int:
    """Voxelise a generated room and partition it into windows with every scheme."""
    pts = synthetic_room(args.points, seed=args.seed)
    size = 0.025 if args.voxel_size is None else args.voxel_size
    print(
        f"lahnet {__version__} demo: synthetic room (seed {args.seed}), {len(pts)} points, "
        f"{get_num_threads()} threads"
    )
    t = time.perf_counter()
    voxels = voxel_downsample(pts, size)
    print(f"voxel_downsample({size} m): {len(pts)} -> {len(voxels)} voxels in {_ms(t):.1f} ms")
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
    return 0


def _band(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO-HI such as 0.3-1.0, got {text!r}") from None
    return lo, hi


def synth(args: argparse.Namespace) -> int:
    """Generate a synthetic benchmark in the 3DMatch (indoor) or KITTI (outdoor) layout."""
    from .data.synthetic import synth_indoor, synth_outdoor

    if args.mode == "outdoor":
        t = time.perf_counter()
        out = synth_outdoor(args.out, scans=args.scans, seed=args.seed, sequence=args.sequence)
        print(
            f"wrote KITTI sequence {args.sequence} ({args.scans} scans) to {out} "
            f"in {time.perf_counter() - t:.1f} s"
        )
        return 0
    from ._progress import progress_bar

    bar = progress_bar(not args.no_progress, total=args.pairs, desc="pairs", unit="pair")
    rep = synth_indoor(
        args.out,
        args.pairs,
        overlap=args.overlap,
        seed=args.seed,
        grid=args.grid,
        benchmark=args.benchmark,
        progress=bar.update,
    )
    bar.close()
    print(
        f"wrote {rep.pairs} pairs ({rep.fragments} fragments, {rep.scenes} scenes, overlap "
        f"{min(rep.overlaps):.2f}-{max(rep.overlaps):.2f}) to {rep.out} in {rep.seconds:.1f} s "
        f"({rep.pairs_per_minute:.0f} pairs/min)"
    )
    return 0


def register_command(args: argparse.Namespace) -> int:
    """Register SRC onto TGT with LAHNet features + sc2 or RANSAC (+ ICP)."""
    import json

    from .io import read_points, write_points
    from .pipeline import register

    if args.plot:
        from .plots import _pyplot

        _pyplot()  # a missing matplotlib fails here, before the registration runs
    source = read_points(args.source)  # read once: register and --save-transformed use it
    net, load_s = _load_model(args.weights, args.device)
    reg = register(
        source,
        args.target,
        model=net,
        voxel_size=args.voxel_size,
        num_points=args.num_points,
        refine=args.icp,
        device=args.device,
        seed=args.seed,
        estimator=args.estimator,
        mutual=args.mutual,
        two_sided=not args.one_sided,
        up_axis="xyz".index(args.up_axis),
        **_search_options(args),
    )
    if args.out:
        np.savetxt(args.out, reg.transform, fmt="%.10f")
    if args.save_transformed:
        t = reg.transform
        write_points(args.save_transformed, (source @ t[:3, :3].T + t[:3, 3]).astype(np.float32))
    verdict = (
        "reliable" if reg.reliable else "UNRELIABLE: " + "; ".join(reg.reasons)
    ) + f" - {reg.num_inliers} inliers of {len(reg.correspondences)}, fitness {reg.fitness:.3f}"
    if args.plot:
        from .plots import registration_overlay

        registration_overlay(
            reg.source_points,
            reg.target_points,
            reg.transform,
            args.plot,
            title=f"{args.source} -> {args.target}",
            verdict=verdict,
        )
    if not reg.reliable:
        print(
            f"lahnet: warning: the registration may be wrong: {'; '.join(reg.reasons)}",
            file=sys.stderr,
        )
    if args.json:
        print(json.dumps(reg.to_json()))
        return 0
    _print_matrix("transform (source -> target):", reg.transform, 12, 6)
    print(
        f"fitness {reg.fitness:.4f}, inlier RMSE {reg.inlier_rmse:.4f} m, "
        f"{len(reg.correspondences)} correspondences, inlier ratio {reg.inlier_ratio:.3f}"
    )
    if reg.reversed:
        print("two-sided: kept the target registered onto the source (it fits tighter)")
    if reg.search_shortcut:
        print(
            f"rotation search: not needed, the unturned source agreed "
            f"({reg.search_scores[0]} sc2 inliers)"
        )
    elif reg.search_yaw is not None:
        about = "levelled up" if args.level == "estimate" else f"{args.up_axis} axis"
        print(
            f"rotation search: kept the source turned {reg.search_yaw:.0f} deg about the "
            f"{about} ({max(reg.search_scores)} inliers; "
            f"{len(reg.search_scores)} candidates)"
        )
    if reg.search_violations is not None:
        print(
            f"free space: the kept estimate puts {reg.search_violations} points of either "
            "cloud in the other sensor's observed free space (the fewest among its rivals)"
        )
    print(
        f"timings: model loaded in {1e3 * load_s:.0f} ms; registration "
        + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in reg.timings.items())
    )
    return 0


def _points_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a list like 5000,2500, got {text!r}") from None


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected i/n such as 0/4, got {text!r}") from None
    return i, n


def evaluate_command(args: argparse.Namespace) -> int:
    """Run the published protocol on a benchmark; writes pairs.csv and summary.{json,md}."""
    import json

    from .evaluate import EvalConfig, evaluate, threshold_curves

    # Optional dependencies are checked before minutes of work, not after.
    if args.plots:
        from .plots import _pyplot

        _pyplot()
    if args.method == "fpfh":
        import importlib.util

        if importlib.util.find_spec("open3d") is None:
            raise ValueError("--method fpfh needs open3d: pip install open3d")
    cfg = EvalConfig(
        benchmark=args.benchmark,
        data_root=args.data_root or "",
        benchmarks_dir=args.benchmarks_dir,
        split=args.split,
        estimator=args.estimator,
        estimate_on=args.estimate_on,
        compat_distance=args.compat_distance,
        method=args.method,
        weights=args.weights,
        voxel_size=args.voxel_size,
        num_points=args.num_points,
        out=args.out,
        shard=args.shard,
        missing=args.missing,
        device=args.device,
        max_pairs=args.max_pairs,
        **_search_options(args),
    )
    summary = evaluate(cfg, progress=not args.no_progress)
    if summary is None:
        print(
            f"shard {cfg.shard[0]}/{cfg.shard[1]} done; the summary is written when every "
            "shard has finished"
        )
        return 0
    out = Path(cfg.out)
    if args.plots:
        from .plots import recall_vs_points, threshold_figure

        rows = [json.loads(p.read_text()) for p in sorted((out / "pairs").glob("*.json"))]
        threshold_figure(
            threshold_curves(rows, max(cfg.num_points), cfg.tau1, cfg.tau2),
            out / "fmr_thresholds.png",
            label=cfg.method,
        )
        metric = "success" if cfg.benchmark == "KITTI" else "rr"
        recall_vs_points(summary, out / "recall_vs_points.png", metric=metric)
    print((out / "summary.md").read_text(), end="")
    return 0


def docs_command(args: argparse.Namespace) -> int:
    """Print a bundled documentation page (or, without a name, the list of pages)."""
    from .docs_index import page, pages, summary

    if args.name is None:
        for name, path in pages().items():
            print(f"{name:<14} {summary(path)}")
        print("\nlahnet docs NAME prints a page; --path prints where it is (figures lie beside it)")
        return 0
    path = page(args.name)
    print(path if args.path else path.read_text(encoding="utf-8"), end="\n" if args.path else "")
    return 0


def train_command(args: argparse.Namespace) -> int:
    """Train a model; see lahnet_rs.train."""
    from .train import train
    from .train_config import config_from_args

    path = train(config_from_args(args), resume=args.resume, overwrite=args.overwrite)
    print(f"exported {path}")
    return 0


def _load_model(weights: Any, device: Any) -> tuple[Any, float]:
    """The model and the seconds it took to load (for the CPU without transformers the
    torch-free ConvNet; else the torch model, whose first load imports torch), which the
    registration's own timings should not count."""
    from .pipeline import model_for_inference

    t = time.perf_counter()
    net = model_for_inference(weights, device)
    return net, time.perf_counter() - t


def _search_options(args: argparse.Namespace) -> dict[str, Any]:
    """The rotation-search keywords that register and EvalConfig share, from _search_args."""
    return {
        "rotation_search": args.rotation_search,
        "reorient": args.reorient,
        "level": args.level == "estimate",
        "search_scorer": args.search_scorer,
        "shortcut": not args.no_shortcut,
        "free_space": args.free_space,
        "free_space_rivals": args.free_space_rivals,
        "yaw_candidates": args.yaw_candidates,
        "sc2_sample": args.sc2_sample,
        "grids": args.grids,
    }


def _search_args(
    p: argparse.ArgumentParser,
    default: int | None,
    help: str,
    free_space: bool,
    rivals: bool | None = False,
    sc2_sample: int = 0,
) -> None:
    """--rotation-search (its default and help differ by command), --reorient, --level,
    --search-scorer, --no-shortcut, --free-space, --free-space-rivals, --sc2-sample (their
    defaults differ by command) and --yaw-candidates."""
    p.add_argument("--rotation-search", type=int, default=default, help=help)
    p.add_argument(
        "--sc2-sample",
        type=int,
        default=sc2_sample,
        help="the shortcut's sc2 runs on this many of its matches and refits its winner on "
        "all of them, and the staged search's first-stage scores stop after a first pass on "
        "as many when a fifth of them are inliers (0: always the full estimator)",
    )
    p.add_argument(
        "--yaw-candidates",
        choices=YAW_CANDIDATES,
        default=DEFAULT_YAW_CANDIDATES,
        help="the search's yaws: the --rotation-search grid (grid); four from the two "
        "clouds' levelled wall normals where they show walls (walls: faster, but it "
        "registered fewer dev-val pairs); the grid with those snapped in (snapped); the grid "
        "yaws nearest those first, the rest only when no confident estimate came of them "
        "(staged, the default: the grid's pairs, faster)",
    )
    p.add_argument(
        "--grids",
        type=int,
        choices=GRIDS,
        default=DEFAULT_GRIDS,
        help="voxel grids every feature is averaged over: 1, or 2 (also the grid offset by "
        "half a voxel on every axis)",
    )
    p.add_argument(
        "--reorient",
        type=int,
        default=DEFAULT_REORIENT,
        help="after the rotation search, describe the source again turned by the kept "
        "estimate's rotation this many times (0: not)",
    )
    p.add_argument(
        "--level",
        choices=("estimate", "axis"),
        default="estimate",
        help="yaw candidates about each cloud's up direction estimated from its horizontal "
        "surfaces (estimate) or about the fixed up axis (axis)",
    )
    p.add_argument(
        "--search-scorer",
        choices=SCORERS,
        default=DEFAULT_SCORER,
        help="what the rotation search's full candidate scores count: sc2 inliers among "
        "every nearest feature, or RANSAC inliers among mutual matches",
    )
    p.add_argument(
        "--no-shortcut",
        action="store_true",
        help="always run the rotation search (by default an unturned source whose matches "
        "are 40%% sc2 inliers is kept without it)",
    )
    p.add_argument(
        "--free-space",
        action=argparse.BooleanOptionalAction,
        default=free_space,
        help="both clouds are in their sensors' frames (sensor at the origin, as 3DMatch "
        "fragments and KITTI scans): keep the search candidate that puts the fewest points in "
        "the space the other sensor saw empty, among those with half the best one's inliers",
    )
    p.add_argument(
        "--free-space-rivals",
        action=argparse.BooleanOptionalAction,
        default=rivals,
        help="with --free-space, also judge the candidates a clear coarse winner spared (with "
        "half its coarse score) and sc2's distinct runner-up fits of every candidate"
        + (
            ""
            if rivals is False
            else "; evaluate's sc2 estimate judges its runner-ups too "
            "(default: on for lahnet on 3DMatch / 3DLoMatch with free space)"
        ),
    )


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(prog="lahnet", description=__doc__, formatter_class=fmt)
    parser.add_argument("--version", action="version", version=f"lahnet {__version__}")
    parser.add_argument(
        "--threads",
        type=int,
        default=0,
        help="threads of the Rust core (0 = RAYON_NUM_THREADS or all CPUs)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "demo", formatter_class=fmt, help="register a generated pair with the bundled weights"
    )
    p.add_argument("--seed", type=int, default=2, help="seed of the generated scene")
    p.add_argument("--weights", default="default", help="model saved by LAHNet.save")
    p.add_argument("--voxel-size", type=float, help="voxel size (m); default: the model's")
    p.add_argument("--windows", action="store_true", help="show the window partitions instead")
    p.add_argument("--points", type=int, default=200_000, help="points in the room (--windows)")
    p.add_argument("--window-size", type=int, default=128, help="points per window (--windows)")
    p.set_defaults(func=demo)
    p = sub.add_parser(
        "synth",
        formatter_class=fmt,
        help="generate a synthetic benchmark (3DMatch or KITTI layout)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--pairs", type=int, default=20, help="fragment pairs to write (indoor)")
    p.add_argument("--mode", choices=("indoor", "outdoor"), default="indoor")
    p.add_argument(
        "--overlap",
        type=_band,
        default=(0.3, 1.0),
        help="overlap band LO-HI (3DMatch-like 0.3-1.0, 3DLoMatch-like 0.1-0.3)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grid", type=float, default=0.01, help="fragment grid (m), indoor")
    p.add_argument("--benchmark", default="3DMatch", help="ground-truth folder name, indoor")
    p.add_argument("--scans", type=int, default=60, help="LiDAR scans, outdoor")
    p.add_argument("--sequence", default="00", help="KITTI sequence name, outdoor")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=synth)
    p = sub.add_parser(
        "register", formatter_class=fmt, help="register SRC onto TGT; prints the 4x4 transform"
    )
    p.add_argument("source", help="source cloud (.ply, .pcd, .npy, .npz, .pth, .bin)")
    p.add_argument("target", help="target cloud")
    p.add_argument("--weights", default="default", help="model saved by LAHNet.save / lahnet train")
    p.add_argument("--voxel-size", type=float, help="voxel size (m); default: the model's")
    p.add_argument("--num-points", type=int, default=5000, help="sampled voxels per cloud")
    p.add_argument("--icp", action="store_true", help="refine with point-to-point ICP")
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default="sc2",
        help="transform estimator: spatial compatibility (SC2-PCR style) or RANSAC",
    )
    p.add_argument(
        "--mutual",
        action="store_true",
        help="estimate on mutual nearest features only (default: every nearest feature)",
    )
    p.add_argument(
        "--one-sided",
        action="store_true",
        help="do not also register the target onto the source when the search was needed "
        "(by default the direction that fits tighter after ICP is kept)",
    )
    _search_args(
        p,
        DEFAULT_ROTATION_SEARCH,
        "describe the source under this many yaw rotations about --up-axis and keep "
        "the candidate whose matches agree best (1: off)",
        free_space=False,  # a user's clouds may be in any frame
        sc2_sample=REGISTER_SC2_SAMPLE,
    )
    p.add_argument(
        "--up-axis",
        choices=("x", "y", "z"),
        default="y",
        help="the clouds' up/down axis: y for RGB-D camera frames (3DMatch), z for LiDAR",
    )
    p.add_argument("--device", default=None, help="torch device for the network (cpu, cuda)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the transform as a 4x4 text file")
    p.add_argument("--plot", help="write a before/after PNG")
    p.add_argument("--save-transformed", help="write the source cloud moved onto the target")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=register_command)
    p = sub.add_parser(
        "evaluate", formatter_class=fmt, help="run the 3DMatch/3DLoMatch/KITTI protocol"
    )
    p.add_argument("--benchmark", choices=("3DMatch", "3DLoMatch", "KITTI"), default="3DMatch")
    p.add_argument(
        "--data-root",
        help="fragments (or KITTI dataset) folder; with --split, default: the dev scene "
        "under $LAHNET_SHARED or ../shared",
    )
    p.add_argument("--benchmarks-dir", help="folder holding 3DMatch/ and 3DLoMatch/ gt files")
    p.add_argument(
        "--split",
        choices=("dev-train", "dev-val"),
        help="only the dev scene's (redkitchen) pairs of fragments 0-29 or 30-59",
    )
    p.add_argument("--method", choices=("lahnet", "fpfh"), default="lahnet")
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default="ransac",
        help="transform estimator (RANSAC: the published protocols)",
    )
    p.add_argument(
        "--estimate-on",
        choices=("mutual", "all", "both", "top"),
        help="correspondences given to the estimator: mutual nearest features, every "
        "sampled source point's nearest target feature (SC2-PCR's input), those and "
        "every target point's nearest source feature (two-way), or every sampled source "
        "point's 3 nearest target features (2 at 5000 points: at most 10 000; top). "
        "Default: top for sc2 with the free-space rivals (lahnet indoors), else mutual",
    )
    p.add_argument(
        "--compat-distance",
        type=float,
        help="sc2's compatibility threshold in metres (default: its inlier distance; "
        "half of it suits low-inlier features such as FPFH, docs/estimation.md)",
    )
    p.add_argument("--weights", default="default", help="model saved by LAHNet.save")
    p.add_argument(
        "--voxel-size", type=float, help="default: the model's (else 0.025, 0.3 on KITTI)"
    )
    p.add_argument("--num-points", type=_points_list, default=(5000, 2500, 1000, 500, 250))
    p.add_argument("--out", default="results/eval")
    p.add_argument("--shard", type=_shard, default=(0, 1), help="i/n: this process's share")
    p.add_argument(
        "--missing",
        choices=("error", "skip"),
        default="error",
        help="pairs whose fragments are absent: fail, or skip them",
    )
    _search_args(
        p,
        None,
        "yaw candidates of the source about the camera's y axis (1: off); default: "
        f"{DEFAULT_ROTATION_SEARCH} for lahnet indoors, 1 for FPFH and KITTI",
        free_space=True,  # the benchmarks' fragments and scans are in their sensors' frames
        rivals=None,  # EvalConfig decides by method and benchmark
    )
    p.add_argument("--max-pairs", type=int, default=0)
    p.add_argument("--device")
    p.add_argument("--plots", action="store_true", help="also write the threshold/recall PNGs")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=evaluate_command)
    from .train_config import add_arguments

    p = sub.add_parser(
        "train",
        formatter_class=fmt,
        help="train LAHNet (FCGF's recipe); see lahnet_rs/configs/*.yaml (--config NAME)",
    )
    add_arguments(p)
    p.set_defaults(func=train_command)
    p = sub.add_parser(
        "docs", formatter_class=fmt, help="print the documentation bundled with the package"
    )
    p.add_argument("name", nargs="?", help="page (evaluation, training, ...); none: list them")
    p.add_argument("--path", action="store_true", help="print the page's file path instead")
    p.set_defaults(func=docs_command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        set_num_threads(args.threads)
        return args.func(args)
    except (ValueError, TypeError, OSError) as e:
        print(f"lahnet: error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        if e.name != "torch":
            raise
        why = str(e) if HINT in str(e) else f"this command needs PyTorch, not installed: {HINT}"
        print(f"lahnet: error: {why}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lahnet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
