"""``lr.register``: two clouds in, a source->target transform out.

voxelise -> geometry plans -> LAHNet features -> ``num_points`` sampled voxels per cloud ->
mutual nearest features (Rust) -> RANSAC (Rust) -> optional point-to-point ICP (Rust).
:func:`estimate` is the part after the features, for correspondences from anywhere.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from . import _native
from ._validate import as_points, integer, number, positive_float
from .correspond import as_transform, mutual_matches
from .io import read_points
from .ransac import RansacResult, Sc2Result, ransac
from .ransac import estimator as get_estimator
from .rotation_search import (
    CONFIDENT_SHARE,
    DEFAULT_GRIDS,
    DEFAULT_REORIENT,
    DEFAULT_ROTATION_SEARCH,
    DEFAULT_SCORER,
    DEFAULT_YAW_CANDIDATES,
    FREE_SPACE_SHARE,
    REGISTER_SC2_SAMPLE,
    Described,
    SearchResult,
    check_grids,
    check_options,
    search,
    unturned,
)

WEIGHTS = Path(__file__).resolve().parent / "weights"


@dataclass(frozen=True)
class IcpResult:
    transform: npt.NDArray[np.float64]
    fitness: float
    inlier_rmse: float
    iterations: int


def icp(
    source: Any,
    target: Any,
    init: Any = None,
    *,
    max_distance: float = 0.05,
    max_iterations: int = 50,
    tolerance: float = 1e-6,
) -> IcpResult:
    """Point-to-point ICP from ``init`` (identity by default): nearest target point of every
    moved source point, pairs beyond ``max_distance`` dropped, Kabsch, until converged."""
    s, t = as_points(source, "source"), as_points(target, "target")
    init = np.eye(4) if init is None else as_transform(init, "init")
    m, fit, rmse, it = _native.icp(
        s,
        t,
        init,
        positive_float(max_distance, "max_distance"),
        integer(max_iterations, "max_iterations", minimum=1, maximum=100_000),
        number(tolerance, "tolerance"),
    )
    return IcpResult(m, fit, rmse, it)


# The verdict's thresholds (minimum inliers, minimum share of the correspondences that are
# inliers), calibrated on the 185 dev-val pairs (scripts/calibrate_verdict.py,
# docs/evaluation.md), per kind of correspondences: every nearest feature ("all", what
# register gives sc2 by default) or mutual nearest features ("mutual"). Below either, an
# estimate is most often wrong.
VERDICT_THRESHOLDS: dict[str, tuple[int, float]] = {"all": (100, 0.05), "mutual": (40, 0.05)}
MIN_INLIERS, MIN_INLIER_RATIO = VERDICT_THRESHOLDS["all"]
MIN_ICP_FITNESS = 0.05  # share of source points with a target point after ICP
#: Two-sided ``register`` does not search the backward direction when at least this share
#: of the forward estimate's correspondences are its inliers: no wrong forward estimate
#: came near it (docs/evaluation.md, "Two-sided registration"). The staged search's
#: confidence is the same share (``rotation_search.CONFIDENT_SHARE``).
CONFIDENT_FORWARD = CONFIDENT_SHARE


@dataclass(frozen=True)
class Registration:
    """Result of :func:`register` / :func:`estimate`."""

    transform: npt.NDArray[np.float64]  # (4, 4) source -> target
    correspondences: npt.NDArray[np.int64]  # (K, 2) into source_points / target_points
    source_points: npt.NDArray[np.float32]
    target_points: npt.NDArray[np.float32]
    inlier_ratio: float  # share of correspondences RANSAC kept
    ransac: RansacResult
    icp: IcpResult | None = None
    timings: dict[str, float] = field(default_factory=dict)
    matching: str = "all"  # the kind of correspondences: "all" or "mutual" (the verdict's)
    # rotation search: the yaw (degrees) of the kept candidate and every candidate's score
    search_yaw: float | None = None
    search_scores: list[int] = field(default_factory=list)
    # the unturned source agreed and no candidate was described (search_scores: its score)
    search_shortcut: bool = False
    # two-sided: the estimate came from registering the target onto the source (inverted;
    # the search fields are that run's)
    reversed: bool = False
    # free_space: the kept estimate's free-space violations (None when not checked)
    search_violations: int | None = None
    # the wall prior's yaws were among the candidates (yaw_candidates walls, snapped or
    # staged)
    search_prior: bool = False
    # the staged search kept a confident estimate of the prior's candidates: the rest of the
    # grid was not described
    search_early: bool = False
    # two-sided: the backward direction was searched (not when the forward one was confident)
    backward_searched: bool = False

    @property
    def fitness(self) -> float:
        return self.icp.fitness if self.icp is not None else self.ransac.fitness

    @property
    def inlier_rmse(self) -> float:
        return self.icp.inlier_rmse if self.icp is not None else self.ransac.inlier_rmse

    @property
    def num_inliers(self) -> int:
        return int(self.ransac.inliers.sum())

    @property
    def reasons(self) -> list[str]:
        """Why the estimate may be wrong (empty when it looks reliable)."""
        why = []
        min_inliers, min_ratio = VERDICT_THRESHOLDS[self.matching]
        if not self.ransac.success:
            why.append("the estimator found no consensus")
        if self.num_inliers < min_inliers:
            why.append(f"too few inliers ({self.num_inliers} < {min_inliers})")
        if self.inlier_ratio < min_ratio:
            why.append(
                f"low inlier ratio ({self.inlier_ratio:.3f} < {min_ratio} of "
                f"{len(self.correspondences)} correspondences)"
            )
        if self.icp is not None and self.icp.fitness < MIN_ICP_FITNESS:
            why.append(f"low fitness after ICP ({self.icp.fitness:.3f} < {MIN_ICP_FITNESS})")
        return why

    @property
    def reliable(self) -> bool:
        """The verdict: False flags an estimate that is likely wrong (see :attr:`reasons`);
        its rates on the dev-val pairs are in docs/evaluation.md."""
        return not self.reasons

    def to_json(self) -> dict[str, Any]:
        return {
            "reliable": self.reliable,
            "reasons": self.reasons,
            "inliers": self.num_inliers,
            "transform": self.transform.tolist(),
            "fitness": self.fitness,
            "inlier_rmse": self.inlier_rmse,
            "inlier_ratio": self.inlier_ratio,
            "correspondences": len(self.correspondences),
            "ransac_iterations": self.ransac.iterations,
            "ransac_success": self.ransac.success,
            # sc2's sampled first pass decided the estimate (register's shortcut)
            "sc2_sampled": bool(getattr(self.ransac, "sampled", False)),
            "icp_iterations": None if self.icp is None else self.icp.iterations,
            "search_yaw_deg": self.search_yaw,
            "search_scores": self.search_scores,
            "search_shortcut": self.search_shortcut,
            "reversed": self.reversed,
            "search_violations": self.search_violations,
            "search_prior": self.search_prior,
            "search_early": self.search_early,
            "backward_searched": self.backward_searched,
            "timings_s": self.timings,
        }


def as_cloud(x: Any, name: str) -> npt.NDArray[np.float32]:
    """A path, an (N, 3) array or an ``open3d.geometry.PointCloud`` as float32 points."""
    if isinstance(x, str | Path):
        return read_points(x)
    if hasattr(x, "points") and not isinstance(x, np.ndarray):  # open3d PointCloud
        return as_points(np.asarray(x.points), name)
    return as_points(x, name)


def estimate(
    source_points: Any,
    target_points: Any,
    correspondences: Any,
    *,
    distance: float = 0.05,
    max_iterations: int = 50_000,
    confidence: float = 0.999,
    seed: int = 0,
    refine: bool | dict[str, Any] = False,
    icp_source: Any = None,
    icp_target: Any = None,
    estimator: str = "ransac",
    **estimator_options: Any,
) -> Registration:
    """A transform from given correspondences — ``estimator="ransac"`` (:func:`ransac`) or
    ``"sc2"`` (:func:`sc2`, spatial compatibility; ``estimator_options`` go to it, and the
    RANSAC-only ``max_iterations``/``confidence``/``seed`` are ignored) — then optional ICP
    (``refine=True`` or a dict of :func:`icp` arguments) on ``icp_source``/``icp_target``
    (default: the same points). ``Registration.ransac`` holds the estimator's result."""
    s, t = as_points(source_points, "source_points"), as_points(target_points, "target_points")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    fn = get_estimator(estimator)
    if fn is ransac:
        estimator_options = dict(
            max_iterations=max_iterations, confidence=confidence, seed=seed, **estimator_options
        )
    res = fn(s, t, correspondences, distance=distance, **estimator_options)
    timings[estimator] = time.perf_counter() - t0
    return _registration(
        s, t, correspondences, res, timings, distance, refine, icp_source, icp_target
    )


def _registration(
    s: npt.NDArray[np.float32],
    t: npt.NDArray[np.float32],
    correspondences: Any,
    res: RansacResult,
    timings: dict[str, float],
    distance: float,
    refine: bool | dict[str, Any],
    icp_source: Any,
    icp_target: Any,
) -> Registration:
    """The :class:`Registration` of an estimate, after ICP when ``refine`` asks for it."""
    refined = None
    transform = res.transform
    if refine:
        kw = {"max_distance": distance, **(refine if isinstance(refine, dict) else {})}
        t0 = time.perf_counter()
        refined = icp(
            s if icp_source is None else icp_source,
            t if icp_target is None else icp_target,
            res.transform,
            **kw,
        )
        timings["icp"] = time.perf_counter() - t0
        transform = refined.transform
    corr = np.asarray(correspondences, dtype=np.int64).reshape(-1, 2)
    ir = float(res.inliers.mean()) if len(res.inliers) else 0.0
    return Registration(transform, corr, s, t, ir, res, refined, timings)


def model_voxel_size(model: Any, fallback: float = 0.025) -> float:
    """The voxel size a model was trained at (its config's ``voxel_size``), read from the
    JSON alone for a path; ``fallback`` when the config does not say."""
    import json

    from .model.config import model_base

    if not isinstance(model, str | Path):
        v = getattr(getattr(model, "config", None), "voxel_size", None)  # LAHNet, ConvNet
    else:
        path = WEIGHTS / "default" if model == "default" else model
        try:
            v = json.loads(model_base(path).with_suffix(".json").read_text())["config"][
                "voxel_size"
            ]
        except (OSError, ValueError, KeyError, TypeError):
            v = None  # resolve_model reports unreadable files
    return float(v) if v else fallback


def resolve_model(model: Any, device: Any = None) -> Any:
    """``"default"`` (the bundled weights), a path saved by ``LAHNet.save`` (both loaded as
    the torch ``LAHNet``), or a model (``LAHNet`` or ``ConvNet``) as it is."""
    from .model.engine import ConvNet

    if isinstance(model, ConvNet):
        return model
    if isinstance(model, str | Path):
        from .model import load_model

        if model == "default":
            model = WEIGHTS / "default.safetensors"
            if not model.is_file():
                raise ValueError(
                    f"the bundled default weights are missing ({model}); reinstall lahnet or "
                    "pass model=<path to a model saved by LAHNet.save or exported by lahnet "
                    "train>"
                )
        return load_model(model, device=device)
    from .model import LAHNet

    if isinstance(model, LAHNet):
        return model
    raise TypeError(
        f"model must be 'default', a path, a LAHNet or a ConvNet, got {type(model).__name__}"
    )


def model_for_inference(model: Any, device: Any) -> Any:
    """The network ``register`` describes with: a given model as it is; ``"default"`` or a
    saved path loaded once per process and reused while its files are unchanged (a call
    loaded the bundled weights and folded their batch norm again each time: about 65 ms, a
    third of a 3DMatch pair's registration). A convolution-only model for the CPU loads as
    the torch-free :class:`~lahnet_rs.model.engine.ConvNet`, so registering never imports
    torch; others as :func:`resolve_model`'s ``LAHNet``. Inference never changes the model,
    so sharing it is safe; training loads its own (:func:`resolve_model`)."""
    if not isinstance(model, str | Path):
        return resolve_model(model, device)
    from .model.config import model_base

    base = WEIGHTS / "default" if model == "default" else model_base(model)
    try:
        config = base.with_suffix(".json").read_bytes()
        w = base.with_suffix(".safetensors").stat()
    except (OSError, ValueError):
        return resolve_model(model, device)  # it reports the missing or unreadable file
    stamp = (config, w.st_mtime_ns, w.st_ctime_ns, w.st_size, w.st_ino)
    return _cached_model(str(base.resolve()), stamp, model == "default", _device_name(device))


def _device_name(device: Any) -> str | None:
    if device is None or isinstance(device, str):
        return device
    return str(device)  # a torch.device


@functools.lru_cache(maxsize=4)
def _cached_model(base: str, _stamp: tuple[Any, ...], default: bool, device: str | None) -> Any:
    from .model.config import read_config
    from .model.engine import ConvNet

    path = "default" if default else base
    if device in (None, "cpu") and ConvNet.supports(read_config(base)[0]):
        return ConvNet.load(base)
    return resolve_model(path, device)


def register(
    source: Any,
    target: Any,
    *,
    model: Any = "default",
    voxel_size: float | None = None,
    num_points: int = 5000,
    mutual: bool = False,
    ransac: dict[str, Any] | None = None,
    refine: bool | dict[str, Any] = False,
    device: Any = None,
    seed: int = 0,
    estimator: str = "sc2",
    rotation_search: int = DEFAULT_ROTATION_SEARCH,
    up_axis: int = 1,
    reorient: int = DEFAULT_REORIENT,
    level: bool = True,
    search_scorer: str = DEFAULT_SCORER,
    shortcut: bool = True,
    two_sided: bool = True,
    free_space: bool = False,
    free_space_rivals: bool = False,
    sc2_sample: int = REGISTER_SC2_SAMPLE,
    yaw_candidates: str = DEFAULT_YAW_CANDIDATES,
    grids: int = DEFAULT_GRIDS,
) -> Registration:
    """Registers ``source`` onto ``target`` (arrays, paths or Open3D point clouds).

    ``voxel_size`` defaults to the one the model was trained at (2.5 cm if it does not say);
    ``estimator`` is ``"sc2"`` (spatial compatibility, :func:`sc2`, the default) or
    ``"ransac"``; the correspondences are every sampled source voxel's nearest target
    feature, or only mutual nearest neighbours with ``mutual=True`` (the default pair,
    non-mutual + sc2, registered the most dev-val pairs with both lahnet and FPFH features:
    docs/estimation.md);
    ``ransac`` overrides :func:`estimate`'s estimator settings (distance defaults to 2 voxels);
    ``refine`` adds point-to-point ICP on the voxelised clouds; ``device`` runs the network
    there (``"cuda"`` when asked and available); ``rotation_search`` describes the source
    under that many yaw rotations about coordinate ``up_axis`` (1 = y, an upright camera's
    down axis; 2 = z for LiDAR) and keeps the best-agreeing candidate
    (:mod:`lahnet_rs.rotation_search`; 1 switches it off), then describes it ``reorient``
    more times turned by the kept estimate's rotation (0: not); with ``level`` the yaws are
    about each cloud's up direction estimated from its horizontal surfaces
    (:mod:`lahnet_rs.up`) instead of the fixed axis; ``search_scorer`` is what the search's
    full scores count (``"sc2"``: sc2 inliers among every nearest feature; ``"ransac"``);
    with ``shortcut`` an unturned source that already agrees well (40 % of its matches are
    sc2 inliers) is kept without the search. With ``two_sided``, a pair that needed the
    search (no shortcut) is also registered the other way, target onto source, unless a
    ``CONFIDENT_FORWARD`` share of the forward estimate's matches are its inliers, and the
    direction whose estimate fits tighter after ICP (:func:`two_sided_judge`) is kept
    (``Registration.reversed``, ``backward_searched``; docs/evaluation.md, "Two-sided
    registration").
    ``free_space=True`` says both clouds are in their sensors' frames (sensor at the origin,
    as 3DMatch fragments and raw scans): the search then keeps, of its candidates with at
    least half the best one's inliers, the one that puts the fewest points in the space
    the other sensor saw empty, and two-sided registration picks its direction the same way
    (:mod:`lahnet_rs.freespace`; docs/evaluation.md, "Free space"); ``free_space_rivals``
    widens the candidates judged so (:func:`lahnet_rs.rotation_search.search`).
    ``sc2_sample``: the shortcut's sc2 runs on this many of its matches and refits that
    winner on all of them (several times faster; the shortcut's yes or no was the full
    estimator's on every pair measured); 0 always runs the full estimator
    (docs/estimation.md, "The shortcut's sample decides"). ``yaw_candidates``:
    ``"staged"`` (the default) describes first the four grid yaws nearest those that
    align the two clouds' levelled walls (:mod:`lahnet_rs.yaw`) and the rest of the grid
    only when their estimate is not confident (``CONFIDENT_SHARE`` of its matches inliers;
    ``Registration.search_early``);
    ``"grid"`` always the whole grid; ``"walls"`` the four wall yaws instead of the grid
    (faster, but fewer pairs registered); ``"snapped"`` the grid with those yaws in it
    (docs/evaluation.md, "Yaw prior" and "Staged yaw candidates"). The
    backward direction of ``two_sided`` reuses the forward search's descriptions of the
    unturned clouds and their up estimates. ``grids=2`` averages every feature over the
    voxel grid and the grid offset by half a voxel (docs/evaluation.md, "Two voxel grids").
    """
    t_all = time.perf_counter()
    src, tgt = as_cloud(source, "source"), as_cloud(target, "target")
    n = integer(num_points, "num_points", minimum=3, maximum=100_000_000)
    sample = integer(sc2_sample, "sc2_sample", minimum=0, maximum=40_000)
    if not isinstance(two_sided, bool):
        raise TypeError(f"two_sided must be True or False, got {two_sided!r}")
    check_options(
        level,
        search_scorer,
        "search_scorer",
        shortcut,
        free_space,
        free_space_rivals,
        yaw_candidates,
    )
    net = model_for_inference(model, device)
    size = model_voxel_size(net) if voxel_size is None else voxel_size
    size = positive_float(size, "voxel_size")
    one = _OneWay(
        net=net,
        size=size,
        num_points=n,
        mutual=mutual,
        ransac=ransac,
        device=device,
        seed=seed,
        estimator=estimator,
        rotation_search=rotation_search,
        up_axis=up_axis,
        reorient=reorient,
        level=level,
        search_scorer=search_scorer,
        shortcut=shortcut,
        free_space=free_space,
        free_space_rivals=free_space_rivals,
        sc2_sample=sample,
        yaw_candidates=yaw_candidates,
        grids=check_grids(grids),
    )
    reg, sv, tv, described = one(src, tgt)
    if two_sided and not reg.search_shortcut and reg.inlier_ratio < CONFIDENT_FORWARD:
        t0 = time.perf_counter()
        # the roles swap: the forward search's target is the backward one's source
        back, bsv, btv, _ = one(tgt, src, None if described is None else described[::-1])
        if (
            free_space_judge(reg, back)
            if free_space
            else two_sided_judge(reg, sv, tv, back, bsv, btv, 2 * size)
        ):
            reg = _reverse(back)
        reg = replace(reg, backward_searched=True)
        reg.timings["two_sided"] = time.perf_counter() - t0
    if refine:
        kw = {"max_distance": 2 * size, **(refine if isinstance(refine, dict) else {})}
        t0 = time.perf_counter()
        refined = icp(sv, tv, reg.transform, **kw)
        reg.timings["icp"] = time.perf_counter() - t0
        reg = replace(reg, transform=refined.transform, icp=refined)
    reg.timings["total"] = time.perf_counter() - t_all
    return reg


@dataclass(frozen=True)
class _OneWay:
    """One direction of :func:`register`: search, match, estimate (no ICP); called with
    ``(source, target)`` it returns the registration and the two voxelised clouds."""

    net: Any
    size: float
    num_points: int
    mutual: bool
    ransac: dict[str, Any] | None
    device: Any
    seed: int
    estimator: str
    rotation_search: int
    up_axis: int
    reorient: int
    level: bool
    search_scorer: str
    shortcut: bool
    free_space: bool = False
    free_space_rivals: bool = False
    sc2_sample: int = 0
    yaw_candidates: str = DEFAULT_YAW_CANDIDATES
    grids: int = 1

    def __call__(
        self,
        src: npt.NDArray[np.float32],
        tgt: npt.NDArray[np.float32],
        known: tuple[Described | None, Described | None] | None = None,
    ) -> tuple[
        Registration,
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        tuple[Described | None, Described | None] | None,
    ]:
        """``known``: ``search(known=)``; the fourth value is the search's
        ``SearchResult.described``."""
        t0 = time.perf_counter()
        r = search(
            self.net,
            src,
            tgt,
            voxel_size=self.size,
            steps=self.rotation_search,
            seed=self.seed,
            axis=self.up_axis,
            device=self.device,
            reorient=self.reorient,
            level=self.level,
            scorer=self.search_scorer,
            shortcut=self.shortcut,
            free_space=self.free_space,
            free_space_rivals=self.free_space_rivals,
            sc2_sample=self.sc2_sample,
            yaw_candidates=self.yaw_candidates,
            known=known,
            grids=self.grids,
        )
        sv, sf, tv, tf = r.src_points, r.src_features, r.tgt_points, r.tgt_features
        yaw = None if r.yaws is None else r.yaws[r.index]
        scores = r.scores if r.yaws is not None or r.shortcut else []
        found = {
            "search_yaw": yaw,
            "search_scores": scores,
            "search_shortcut": r.shortcut,
            "search_violations": r.violations,
            "search_prior": r.prior is not None and r.prior.usable,
            "search_early": r.early,
        }
        t_feat = time.perf_counter() - t0
        reused = _search_estimate(r, self.estimator, self.mutual, self.num_points, self.ransac)
        if reused is not None:  # the search already ran register's estimator on these matches
            reg = _registration(*reused, {}, 2 * self.size, False, sv, tv)
            timings = {"features": t_feat, **reg.timings}
            return replace(reg, timings=timings, **found), sv, tv, r.described
        rng = np.random.default_rng(self.seed)
        si = np.sort(rng.choice(len(sv), min(self.num_points, len(sv)), replace=False))
        ti = np.sort(rng.choice(len(tv), min(self.num_points, len(tv)), replace=False))
        t0 = time.perf_counter()
        pairs = mutual_matches(sf[si], tf[ti], mutual=self.mutual)
        t_match = time.perf_counter() - t0
        opts = {
            "distance": 2 * self.size,
            "seed": self.seed,
            "estimator": self.estimator,
            **(self.ransac or {}),
        }
        reg = estimate(sv[si], tv[ti], pairs, **opts)
        timings = {"features": t_feat, "matching": t_match, **reg.timings}
        matching = "mutual" if self.mutual else "all"
        return replace(reg, timings=timings, matching=matching, **found), sv, tv, r.described


def two_sided_judge(
    fwd: Registration,
    sv: npt.NDArray[np.float32],
    tv: npt.NDArray[np.float32],
    back: Registration,
    bsv: npt.NDArray[np.float32],
    btv: npt.NDArray[np.float32],
    distance: float,
) -> bool:
    """True when the backward registration (target onto source) should replace the forward
    one: after point-to-point ICP (``max_distance = distance``) from each estimate on its
    own voxelised clouds, its inliers fit tighter (lower RMSE). Chosen on low-overlap pairs
    of an unseen scene, where the estimators' inlier counts did not tell the two apart
    (docs/evaluation.md)."""
    a = icp(sv, tv, fwd.transform, max_distance=distance)
    b = icp(bsv, btv, back.transform, max_distance=distance)
    if b.fitness == 0.0:
        return False
    return a.fitness == 0.0 or b.inlier_rmse < a.inlier_rmse


def free_space_judge(fwd: Registration, back: Registration) -> bool:
    """True when the backward registration should replace the forward one under
    ``free_space``: both have at least ``FREE_SPACE_SHARE`` of the larger inlier count and
    the backward one has fewer free-space violations, or the forward one falls short of that
    share. The violations are counted both ways, so the two directions compare directly."""
    nf, nb = fwd.num_inliers, back.num_inliers
    vf, vb = fwd.search_violations, back.search_violations
    most = max(nf, nb)
    if nb < FREE_SPACE_SHARE * most or vb is None:
        return False
    if nf < FREE_SPACE_SHARE * most or vf is None:
        return True
    return vb < vf


def _reverse(back: Registration) -> Registration:
    """A target-onto-source registration as the source-onto-target one."""
    res = replace(back.ransac, transform=np.linalg.inv(back.ransac.transform))
    return replace(
        back,
        transform=np.linalg.inv(back.transform),
        correspondences=np.ascontiguousarray(back.correspondences[:, ::-1]),
        source_points=back.target_points,
        target_points=back.source_points,
        ransac=res,
        icp=None,
        reversed=True,
    )


def _search_estimate(
    r: SearchResult, estimator: str, mutual: bool, num_points: int, options: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, RansacResult] | None:
    """The kept candidate's sc2 estimate from the search, as source points (in the source's
    frame), target points, correspondences and a result whose transform maps the source
    itself: register's own estimate would repeat it on another sample of the same size.
    None unless register asked for exactly that (sc2 on every nearest feature, no
    estimator options, samples of the size the search scored on)."""
    e = r.scored
    if e is None or not isinstance(e.result, Sc2Result):
        return None
    sizes = (min(num_points, len(r.src_points)), min(num_points, len(r.tgt_points)))
    same_sample = sizes == (len(e.source_index), len(e.target_index))
    if estimator != "sc2" or mutual or options or not same_sample:
        return None
    res = replace(e.result, transform=unturned(e.result.transform, r.rotation))
    return r.src_points[e.source_index], r.tgt_points[e.target_index], e.correspondences, res
