"""The published evaluation protocols (DESIGN.md §5, reference/protocols.md §1-3).

3DMatch / 3DLoMatch, per pair and per number of sampled points n (5000 ... 250): n random
voxels per cloud, nearest features mutual and non-mutual; IR = share of correspondences
within tau1 = 0.1 m under the ground truth; a pair counts for FMR when IR > tau2 = 5 %;
RANSAC on the mutual correspondences gives the estimate, scored by RRE, RTE and the official
gt.info RMSE (registered when <= 0.2 m; registration recall over non-consecutive pairs).
Scene means, then mean and std over scenes, as the paper's tables. KITTI: success when
RTE < 2 m and RRE < 5°, mean RRE / RTE over successful pairs.

Outputs under ``out``: ``pairs/<k>.json`` (one per pair; a rerun skips them, so an interrupted
run resumes; shards ``i/n`` take the pairs with ``k % n == i``), ``features/<k>.npz`` (the
pair's features: with the Interaction Transformer they depend on both clouds, so the cache is
per pair), and once every pair is done ``pairs.csv``, ``summary.json``, ``summary.md``.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._progress import progress_bar
from ._validate import integer, positive_float
from .correspond import mutual_matches, top_k_matches, two_way_matches
from .metrics import kitti_success, rmse_3dmatch, rre, rte
from .ransac import estimator, ransac
from .rotation_search import (
    DEFAULT_GRIDS,
    DEFAULT_REORIENT,
    DEFAULT_ROTATION_SEARCH,
    DEFAULT_SCORER,
    DEFAULT_YAW_CANDIDATES,
    check_grids,
    check_options,
    search,
)

NUM_POINTS = (5000, 2500, 1000, 500, 250)
# The estimator's correspondences: mutual nearest features, every sampled source point's
# nearest target feature, those and every target point's nearest source (two-way), or every
# sampled source point's top_k(n) nearest target features (top).
ESTIMATE_ON = ("mutual", "all", "both", "top")
# "top": 3 nearest features per source point, fewer where n is large, so that sc2 (whose
# cost grows with K^2) gets at most TOP_K_BUDGET correspondences: 2 at 5000 points.
TOP_K, TOP_K_BUDGET = 3, 10_000


def top_k(n: int) -> int:
    """Target features per source point with ``estimate_on="top"``, for n sampled points."""
    return max(1, min(TOP_K, -(-TOP_K_BUDGET // max(n, 1))))


@dataclass
class EvalConfig:
    benchmark: str = "3DMatch"  # 3DMatch | 3DLoMatch | KITTI
    data_root: str = ""
    benchmarks_dir: str | None = None
    method: str = "lahnet"  # lahnet (weights) | fpfh (Open3D)
    weights: str = "default"
    voxel_size: float | None = None  # the weights' (FPFH too), else 0.025; FPFH on KITTI 0.3
    num_points: tuple[int, ...] = NUM_POINTS
    tau1: float = 0.1
    tau2: float = 0.05
    ransac_distance: float | None = None  # 2 voxels by default
    ransac_iterations: int = 50_000
    out: str = "results/eval"
    shard: tuple[int, int] = (0, 1)
    missing: str = "error"
    split: str | None = None  # dev-train | dev-val: the dev scene's fragments (devsplit.py)
    estimator: str = "ransac"  # ransac | sc2
    # mutual | all | both | top: the correspondences the estimator gets; None: top for sc2
    # with free_space_rivals (lahnet indoors), else mutual (the published protocol)
    estimate_on: str | None = None
    compat_distance: float | None = None  # sc2's compatibility threshold (None: its default)
    # Test-time rotation search (rotation_search.py): yaw candidates of the source about the
    # camera's y axis; default 12 for lahnet indoors, 1 (off) for FPFH and KITTI.
    rotation_search: int | None = None
    reorient: int = DEFAULT_REORIENT  # re-orientation rounds after the search
    level: bool = True  # yaws about each cloud's estimated up direction (up.py)
    search_scorer: str = DEFAULT_SCORER  # what the search's full scores count
    shortcut: bool = True  # keep an unturned source that already agrees (rotation_search)
    # grid | walls | snapped | staged: the search's yaws (rotation_search.py, yaw.py)
    yaw_candidates: str = DEFAULT_YAW_CANDIDATES
    # voxel grids every description averages its features over (model/describe.py)
    grids: int = DEFAULT_GRIDS
    # sc2's sampled first passes in the search (rotation_search.search; 0: the full
    # estimator, the protocol's; register's default is REGISTER_SC2_SAMPLE)
    sc2_sample: int = 0
    # the search keeps the candidate that leaves the most free space empty (freespace.py):
    # 3DMatch fragments and KITTI scans are in their sensors' frames
    free_space: bool = True
    # a wider pool for it (rotation_search.search), and sc2's estimate judging its runner-ups
    # by it (_judged_sc2); None: on for lahnet on 3DMatch / 3DLoMatch when free_space is
    free_space_rivals: bool | None = None
    device: str | None = None
    seed: int = 0
    max_pairs: int = 0  # 0 = all
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.benchmark not in ("3DMatch", "3DLoMatch", "KITTI"):
            raise ValueError(
                f"benchmark must be 3DMatch, 3DLoMatch or KITTI, got {self.benchmark!r}"
            )
        if self.split is not None:
            from .data.devsplit import dev_paths, split_fragments

            split_fragments(self.split)
            if self.benchmark == "KITTI":
                raise ValueError("split applies to the 3DMatch / 3DLoMatch dev scene")
            if not self.data_root:
                root, gt = dev_paths()
                self.data_root = str(root)
                self.benchmarks_dir = self.benchmarks_dir or str(gt)
        if not self.data_root:
            raise ValueError("data_root is required (or a dev split, which defaults it)")
        estimator(self.estimator)  # known name
        if self.compat_distance is not None:
            if self.estimator != "sc2":
                raise ValueError("compat_distance applies to the sc2 estimator only")
            self.compat_distance = positive_float(self.compat_distance, "compat_distance")
        if self.method not in ("lahnet", "fpfh"):
            raise ValueError(f"method must be lahnet or fpfh, got {self.method!r}")
        i, n = self.shard
        if not 0 <= i < n:
            raise ValueError(f"shard must be i/n with 0 <= i < n, got {i}/{n}")
        if self.voxel_size is None:
            fallback = 0.3 if self.benchmark == "KITTI" else 0.025
            # FPFH indoors at the weights' resolution too, so `--method fpfh` is compared
            # with `lahnet evaluate` on the same voxels (it used to fall back to 2.5 cm).
            if self.method == "lahnet" or self.benchmark != "KITTI":
                from .pipeline import model_voxel_size

                self.voxel_size = model_voxel_size(self.weights, fallback)
            else:
                self.voxel_size = fallback
        if self.ransac_distance is None:
            self.ransac_distance = 2 * self.voxel_size
        if self.rotation_search is None:
            indoor = self.method == "lahnet" and self.benchmark != "KITTI"
            self.rotation_search = DEFAULT_ROTATION_SEARCH if indoor else 1
        integer(self.rotation_search, "rotation_search", minimum=1, maximum=360)
        integer(self.reorient, "reorient", minimum=0, maximum=10)
        integer(self.sc2_sample, "sc2_sample", minimum=0, maximum=40_000)
        check_grids(self.grids)
        if self.free_space_rivals is None:
            lahnet_indoor = self.method == "lahnet" and self.benchmark != "KITTI"
            self.free_space_rivals = self.free_space is True and lahnet_indoor
        check_options(
            self.level,
            self.search_scorer,
            "search_scorer",
            self.shortcut,
            self.free_space,
            self.free_space_rivals,
            self.yaw_candidates,
        )
        if self.estimate_on is None:  # after free_space_rivals: sc2's judged estimate
            judged = self.estimator == "sc2" and self.free_space_rivals
            self.estimate_on = "top" if judged else "mutual"
        if self.estimate_on not in ESTIMATE_ON:
            raise ValueError(
                f"estimate_on must be mutual, all, both or top, got {self.estimate_on!r}"
            )
        self.num_points = tuple(int(v) for v in self.num_points)


@dataclass(frozen=True)
class EvalPair:
    key: int
    scene: str
    i: int
    j: int
    transform: np.ndarray
    info: np.ndarray | None
    load: Callable[[], tuple[np.ndarray, np.ndarray]]


def benchmark_pairs(cfg: EvalConfig) -> list[EvalPair]:
    if cfg.benchmark == "KITTI":
        from .data.kitti import KITTIOdometry

        data = KITTIOdometry(cfg.data_root)

        def kitti_loader(seq: int, t0: int, t1: int) -> Callable:
            return lambda: (data.scan(seq, t0), data.scan(seq, t1))

        return [
            EvalPair(
                k,
                f"{seq:02d}",
                t0,
                t1,
                data.ground_truth(seq, t0, t1),
                None,
                kitti_loader(seq, t0, t1),
            )
            for k, (seq, t0, t1) in enumerate(data.pairs)
        ]
    from .data.threedmatch import ThreeDMatchBenchmark
    from .io import read_points

    bench = ThreeDMatchBenchmark(
        cfg.data_root, cfg.benchmark, cfg.benchmarks_dir, missing=cfg.missing, split=cfg.split
    )

    def loader(p: Any) -> Callable:
        return lambda: (read_points(p.source_path), read_points(p.target_path))

    return [
        EvalPair(k, p.scene, p.i, p.j, p.transform, p.info, loader(p))
        for k, p in enumerate(bench.pairs)
    ]


# -- features -----------------------------------------------------------------------------


def fpfh_features(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Open3D FPFH on the voxelised cloud (normals within 2 voxels, features within 5)."""
    try:
        import open3d as o3d
    except ImportError:
        raise ValueError("the FPFH baseline needs open3d: pip install open3d") from None
    from .geometry import voxel_downsample

    pts = voxel_downsample(points, voxel)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    f = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )
    return pts, np.ascontiguousarray(np.asarray(f.data).T, dtype=np.float32)


def open3d_fpfh_ransac(
    source: np.ndarray, target: np.ndarray, voxel: float, iterations: int = 50_000
) -> np.ndarray:
    """Open3D's own pipeline end to end, the timing baseline of ``register``: voxel
    downsampling, normals (2 voxels), FPFH (5 voxels) and
    ``registration_ransac_based_on_feature_matching`` (mutual filter, distance 2 voxels,
    ``iterations``, confidence 0.999). Returns the (4, 4) source -> target transform."""
    try:
        import open3d as o3d
    except ImportError:
        raise ValueError("the Open3D baseline needs open3d: pip install open3d") from None
    reg = o3d.pipelines.registration
    clouds = []
    for pts in (source, target):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
        pc = pc.voxel_down_sample(voxel)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        f = reg.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        )
        clouds.append((pc, f))
    res = reg.registration_ransac_based_on_feature_matching(
        clouds[0][0],
        clouds[1][0],
        clouds[0][1],
        clouds[1][1],
        True,
        2 * voxel,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnDistance(2 * voxel)],
        reg.RANSACConvergenceCriteria(iterations, 0.999),
    )
    return np.asarray(res.transformation)


class Features:
    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.model = None
        if cfg.method == "lahnet":
            from .pipeline import model_for_inference

            self.model = model_for_inference(cfg.weights, cfg.device)

    def __call__(self, src: np.ndarray, tgt: np.ndarray) -> tuple[np.ndarray, ...]:
        v = float(self.cfg.voxel_size)
        if self.model is None:
            return (*fpfh_features(src, v), *fpfh_features(tgt, v))
        steps = self.cfg.rotation_search
        r = search(
            self.model,
            src,
            tgt,
            voxel_size=v,
            steps=steps,
            device=self.cfg.device,
            reorient=self.cfg.reorient,
            level=self.cfg.level,
            scorer=self.cfg.search_scorer,
            shortcut=self.cfg.shortcut,
            free_space=self.cfg.free_space,
            free_space_rivals=self.cfg.free_space_rivals,
            yaw_candidates=self.cfg.yaw_candidates,
            sc2_sample=self.cfg.sc2_sample,
            grids=self.cfg.grids,
        )
        return r.src_points, r.src_features, r.tgt_points, r.tgt_features


def cached_features(cfg: EvalConfig, pair: EvalPair, feats: Features) -> tuple[np.ndarray, ...]:
    path = Path(cfg.out) / "features" / f"{pair.key}.npz"
    if path.is_file():
        with np.load(path) as z:
            return z["sp"], z["sf"], z["tp"], z["tf"]
    sp, sf, tp, tf = feats(*pair.load())
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, sp=sp, sf=sf, tp=tp, tf=tf)
    tmp.replace(path)
    return sp, sf, tp, tf


# -- one pair -----------------------------------------------------------------------------


def residuals(sp: np.ndarray, tp: np.ndarray, corr: np.ndarray, t: np.ndarray) -> np.ndarray:
    moved = sp[corr[:, 0]].astype(np.float64) @ t[:3, :3].T + t[:3, 3]
    return np.linalg.norm(moved - tp[corr[:, 1]], axis=1)


def _sampled(corr: np.ndarray, si: np.ndarray, ti: np.ndarray) -> np.ndarray:
    """Correspondences among the sampled points, as indices into the whole clouds."""
    return np.stack([si[corr[:, 0]], ti[corr[:, 1]]], 1) if len(corr) else corr


def _estimate(cfg: EvalConfig, sp: np.ndarray, tp: np.ndarray, corr: np.ndarray, seed: int) -> Any:
    fn = estimator(cfg.estimator)
    d = float(cfg.ransac_distance)
    if fn is ransac:
        return fn(sp, tp, corr, distance=d, max_iterations=cfg.ransac_iterations, seed=seed)
    if cfg.free_space_rivals:
        return _judged_sc2(sp, tp, corr, d, cfg.compat_distance)
    return fn(sp, tp, corr, distance=d, compat_distance=cfg.compat_distance)


def _judged_sc2(
    sp: np.ndarray, tp: np.ndarray, corr: np.ndarray, d: float, compat: float | None
) -> Any:
    """sc2 whose winner and runner-ups compete by the free-space rule, as the search's
    candidates do with ``free_space_rivals`` (``sp``, ``tp``: every voxel of the two
    clouds, in their sensors' frames)."""
    from .freespace import least_violating
    from .ransac import sc2
    from .rotation_search import FREE_SPACE_ALTERNATIVES, FREE_SPACE_SHARE

    r = sc2(sp, tp, corr, distance=d, compat_distance=compat, alternatives=FREE_SPACE_ALTERNATIVES)
    fits = [r, *r.alternatives]
    i, _ = least_violating(
        sp, tp, [(int(f.inliers.sum()), f.transform) for f in fits], d, FREE_SPACE_SHARE
    )
    return r.with_fit(fits[i]) if i else r


def evaluate_pair(cfg: EvalConfig, pair: EvalPair, feats: Features) -> dict[str, Any]:
    t0 = time.perf_counter()
    sp, sf, tp, tf = cached_features(cfg, pair, feats)
    t_feat = time.perf_counter() - t0
    row: dict[str, Any] = {
        "key": pair.key,
        "scene": pair.scene,
        "i": pair.i,
        "j": pair.j,
        "voxels": [len(sp), len(tp)],
        "gt_angle": rre(np.eye(4), pair.transform),
        "feature_s": t_feat,
        "n": {},
    }
    for n in cfg.num_points:
        rng = np.random.default_rng([cfg.seed, pair.key, n])
        si = rng.choice(len(sp), min(n, len(sp)), replace=False)
        ti = rng.choice(len(tp), min(n, len(tp)), replace=False)
        res: dict[str, Any] = {}
        for mutual in (True, False):
            corr = _sampled(mutual_matches(sf[si], tf[ti], mutual=mutual), si, ti)
            d = residuals(sp, tp, corr, pair.transform)
            tag = "mutual" if mutual else "nonmutual"
            res[f"ir_{tag}"] = float((d < cfg.tau1).mean()) if len(d) else 0.0
            res[f"corr_{tag}"] = len(corr)
            if mutual == (cfg.estimate_on == "mutual"):
                est_corr = corr
            if mutual:
                if n == max(cfg.num_points):
                    res["residuals"] = d.astype(np.float32).tolist()
        if cfg.estimate_on == "both":
            est_corr = _sampled(two_way_matches(sf[si], tf[ti]), si, ti)
            res["corr_both"] = len(est_corr)
        elif cfg.estimate_on == "top":
            est_corr = _sampled(top_k_matches(sf[si], tf[ti], top_k(len(si))), si, ti)
            res["corr_top"] = len(est_corr)
        est = np.eye(4)
        res["est_inliers"], res["est_fitness"] = 0, 0.0
        if len(est_corr) >= 3:
            r = _estimate(cfg, sp, tp, est_corr, cfg.seed + pair.key)
            est = r.transform
            # What a user sees of the estimate, to calibrate Registration.reliable on.
            res["est_inliers"], res["est_fitness"] = int(r.inliers.sum()), float(r.fitness)
        res["transform"] = est.tolist()
        res["rre"] = rre(est, pair.transform)
        res["rte"] = rte(est, pair.transform)
        if cfg.benchmark == "KITTI":
            res["success"] = kitti_success(est, pair.transform)
        else:
            res["rmse"] = (
                rmse_3dmatch(est, pair.transform, pair.info) if pair.info is not None else None
            )
            res["success"] = res["rmse"] is not None and res["rmse"] <= 0.2
        row["n"][str(n)] = res
    return row


# -- summary ------------------------------------------------------------------------------


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray(values, dtype=np.float64)
    return (float(v.mean()), float(v.std())) if len(v) else (math.nan, math.nan)


def summarize(cfg: EvalConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "config": {k: v for k, v in asdict(cfg).items() if k != "extra"},
        "pairs": len(rows),
        "by_points": {},
    }
    scenes = sorted({r["scene"] for r in rows})
    for n in cfg.num_points:
        key = str(n)
        per_scene: dict[str, dict[str, float]] = {}
        for s in scenes:
            rs = [r for r in rows if r["scene"] == s]
            m = [r["n"][key] for r in rs]
            d: dict[str, float] = {
                "pairs": len(rs),
                "fmr_mutual": float(np.mean([x["ir_mutual"] > cfg.tau2 for x in m])),
                "fmr_nonmutual": float(np.mean([x["ir_nonmutual"] > cfg.tau2 for x in m])),
                "ir_mutual": float(np.mean([x["ir_mutual"] for x in m])),
                "ir_nonmutual": float(np.mean([x["ir_nonmutual"] for x in m])),
            }
            ok = [x for x in m if x["success"]]
            if cfg.benchmark == "KITTI":
                d["success"] = len(ok) / len(m)
            else:
                evald = [x for r, x in zip(rs, m, strict=True) if r["j"] - r["i"] > 1]
                d["rr"] = float(np.mean([x["success"] for x in evald])) if evald else math.nan
            d["rre"] = float(np.mean([x["rre"] for x in ok])) if ok else math.nan
            d["rte"] = float(np.mean([x["rte"] for x in ok])) if ok else math.nan
            per_scene[s] = d
        metrics = list(next(iter(per_scene.values())).keys()) if per_scene else []
        agg = {}
        for k in metrics:
            if k == "pairs":
                continue
            vals = [v[k] for v in per_scene.values() if not math.isnan(v[k])]
            agg[k] = _mean_std(vals)
        out["by_points"][key] = {"scenes": per_scene, "mean_std": agg}
    if cfg.benchmark != "KITTI":
        out["by_rotation"] = rotation_bins(rows, str(max(cfg.num_points)))
    return out


ROTATION_BINS = (0.0, 15.0, 30.0, 60.0, 180.0)


def rotation_bins(rows: list[dict[str, Any]], n: str) -> list[dict[str, Any]]:
    """Registration recall (pairs with j - i > 1, all scenes pooled) by the ground-truth
    relative rotation angle of the pair: where rotation robustness fails."""
    out = []
    for lo, hi in itertools.pairwise(ROTATION_BINS):
        sel = [
            r["n"][n]["success"]
            for r in rows
            if r["j"] - r["i"] > 1 and lo <= r.get("gt_angle", math.nan) < hi + (hi == 180)
        ]
        rr = float(np.mean(sel)) if sel else math.nan
        out.append({"from_deg": lo, "to_deg": hi, "pairs": len(sel), "rr": rr})
    return out


def markdown(summary: dict[str, Any], cfg: EvalConfig) -> str:
    pct = {"fmr_mutual", "fmr_nonmutual", "ir_mutual", "ir_nonmutual", "rr", "success"}
    lines = [f"# {cfg.benchmark} evaluation ({cfg.method}, {summary['pairs']} pairs)", ""]
    first = summary["by_points"][str(max(cfg.num_points))]
    cols = [k for k in first["mean_std"]]
    lines += [
        "## Mean ± std over scenes, by number of sampled points",
        "",
        "| points | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for n, block in summary["by_points"].items():
        cells = []
        for k in cols:
            m, s = block["mean_std"][k]
            cells.append(f"{100 * m:.1f} ± {100 * s:.1f}" if k in pct else f"{m:.3f} ± {s:.3f}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"## Per scene, {max(cfg.num_points)} points",
        "",
        "| scene | pairs | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 2) + "|",
    ]
    for s, d in first["scenes"].items():
        cells = [f"{100 * d[k]:.1f}" if k in pct else f"{d[k]:.3f}" for k in cols]
        lines.append(f"| {s} | {d['pairs']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "FMR/IR/RR in %; RRE in degrees and RTE in metres over successful pairs; "
        f"tau1 = {cfg.tau1} m, tau2 = {cfg.tau2}; RR over pairs with j - i > 1, "
        "gt.info RMSE <= 0.2 m.",
    ]
    if "by_rotation" in summary:
        bins = summary["by_rotation"]
        lines += [
            "",
            f"## RR by ground-truth rotation angle, {max(cfg.num_points)} points (pooled)",
            "",
            "| rotation | "
            + " | ".join(f"{b['from_deg']:g}-{b['to_deg']:g}°" for b in bins)
            + " |",
            "|---" * (len(bins) + 1) + "|",
            "| pairs | " + " | ".join(str(b["pairs"]) for b in bins) + " |",
            "| RR % | "
            + " | ".join("-" if math.isnan(b["rr"]) else f"{100 * b['rr']:.1f}" for b in bins)
            + " |",
        ]
    return "\n".join(lines) + "\n"


def write_outputs(cfg: EvalConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    out = Path(cfg.out)
    summary = summarize(cfg, rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(markdown(summary, cfg))
    with open(out / "pairs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "scene",
                "i",
                "j",
                "num_points",
                "ir_mutual",
                "ir_nonmutual",
                "rre",
                "rte",
                "rmse",
                "success",
                "transform",
            ]
        )
        for r in rows:
            for n, x in r["n"].items():
                t = " ".join(f"{v:.8g}" for v in np.asarray(x["transform"]).ravel())
                w.writerow(
                    [
                        r["scene"],
                        r["i"],
                        r["j"],
                        n,
                        x["ir_mutual"],
                        x["ir_nonmutual"],
                        x["rre"],
                        x["rte"],
                        x.get("rmse"),
                        x["success"],
                        t,
                    ]
                )
    return summary


# Settings that do not change a pair's numbers (a shard or a device is the same run).
_NEUTRAL = ("out", "shard", "device", "max_pairs", "extra")


def weights_digest(weights: str) -> str | None:
    """SHA-256 (first 16 hex digits) of a model's weights and config files: the same path
    retrained is another model, whose numbers must not be mixed with the old ones."""
    import hashlib

    from .model.config import model_base
    from .pipeline import WEIGHTS

    base = WEIGHTS / "default" if weights == "default" else model_base(weights)
    h = hashlib.sha256()
    for suffix in (".json", ".safetensors"):
        path = base.with_suffix(suffix)
        if not path.is_file():
            return None  # reported by the model loader
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def check_settings(cfg: EvalConfig) -> None:
    """Records the settings of ``cfg.out`` on first use; a later run into the same folder
    with other settings would mix or reuse stale per-pair results, so it is refused."""
    path = Path(cfg.out) / "settings.json"
    mine = {k: v for k, v in asdict(cfg).items() if k not in _NEUTRAL}
    mine["weights_digest"] = weights_digest(cfg.weights) if cfg.method == "lahnet" else None
    mine = json.loads(json.dumps(mine))  # tuples as lists, as stored
    if path.is_file():
        theirs = json.loads(path.read_text())
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        if diff:
            raise ValueError(
                f"{cfg.out} holds results of other settings ({', '.join(diff)} differ); "
                "use another --out or delete it"
            )
    else:
        path.write_text(json.dumps(mine, indent=2) + "\n")


def evaluate(cfg: EvalConfig, *, progress: bool = True) -> dict[str, Any] | None:
    """Runs this shard's pairs (skipping those already done) and, when every pair of the
    benchmark is done, writes the summary; returns it (None while shards are missing)."""
    pairs = benchmark_pairs(cfg)
    if cfg.max_pairs:
        pairs = pairs[: cfg.max_pairs]
    out = Path(cfg.out)
    (out / "pairs").mkdir(parents=True, exist_ok=True)
    check_settings(cfg)
    i, n = cfg.shard
    mine = [p for p in pairs if p.key % n == i and not (out / "pairs" / f"{p.key}.json").is_file()]
    feats = Features(cfg) if mine else None
    bar = progress_bar(progress, total=len(mine), desc="pairs")
    for p in mine:
        assert feats is not None
        row = evaluate_pair(cfg, p, feats)
        tmp = out / "pairs" / f"{p.key}.json.tmp"
        tmp.write_text(json.dumps(row))
        tmp.replace(out / "pairs" / f"{p.key}.json")
        bar.update(1)
    bar.close()
    done = [out / "pairs" / f"{p.key}.json" for p in pairs]
    if not all(d.is_file() for d in done):
        return None
    rows = [json.loads(d.read_text()) for d in done]
    return write_outputs(cfg, rows)


def threshold_curves(
    rows: list[dict[str, Any]], n: int, tau1: float = 0.1, tau2: float = 0.05
) -> dict[str, np.ndarray]:
    """FMR as tau1 varies (tau2 fixed) and as tau2 varies (tau1 fixed), from the stored
    mutual-correspondence residuals at ``n`` points (the paper's threshold figure)."""
    res = [np.asarray(r["n"][str(n)].get("residuals", []), dtype=np.float64) for r in rows]
    t1 = np.linspace(0.01, 0.2, 20)
    t2 = np.linspace(0.01, 0.2, 20)
    fmr1 = np.array(
        [np.mean([(d < a).mean() > tau2 if len(d) else False for d in res]) for a in t1]
    )
    fmr2 = np.array(
        [np.mean([(d < tau1).mean() > b if len(d) else False for d in res]) for b in t2]
    )
    return {"tau1": t1, "fmr_vs_tau1": fmr1, "tau2": t2, "fmr_vs_tau2": fmr2}
