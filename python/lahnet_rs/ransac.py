"""Robust transform estimation from putative correspondences."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from . import _native
from ._validate import as_points, integer, positive_float


@dataclass(frozen=True)
class RansacResult:
    """``transform`` maps source to target (identity when ``success`` is False)."""

    transform: npt.NDArray[np.float64]
    inliers: npt.NDArray[np.bool_]
    inlier_rmse: float
    fitness: float
    iterations: int
    success: bool


def as_correspondences(c: Any) -> npt.NDArray[np.int64]:
    arr = np.asarray(c)
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"correspondences must be integer indices, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"correspondences must have shape (K, 2), got {arr.shape}")
    if (arr < 0).any():
        raise ValueError("correspondence indices must be non-negative")
    return np.ascontiguousarray(arr, dtype=np.int64)


def ransac(
    src_points: Any,
    tgt_points: Any,
    correspondences: Any,
    *,
    distance: float = 0.05,
    max_iterations: int = 50_000,
    confidence: float = 0.999,
    seed: int = 0,
    edge_ratio: float = 0.9,
    refine_rounds: int = 3,
) -> RansacResult:
    """RANSAC on (K, 2) correspondences ``(source, target)``.

    3-point samples, Open3D's edge-length pre-check (``edge_ratio``), Kabsch fits, the
    best hypothesis by inlier count (residual < ``distance``), adaptive termination at
    ``confidence`` capped by ``max_iterations``, then ``refine_rounds`` least-squares
    refits on the inliers. The same seed gives the same result on any number of threads.
    A degenerate set (all collinear) gives ``success=False``, not an error.
    """
    s, t = as_points(src_points, "src_points"), as_points(tgt_points, "tgt_points")
    corr = as_correspondences(correspondences)
    if len(corr) < 3:
        raise ValueError(f"RANSAC needs at least 3 correspondences, got {len(corr)}")
    if not 0 < float(confidence) < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    out = _native.ransac(
        s,
        t,
        corr,
        positive_float(distance, "distance"),
        integer(max_iterations, "max_iterations", minimum=1, maximum=100_000_000),
        float(confidence),
        integer(seed, "seed", minimum=0, maximum=(1 << 64) - 1),
        positive_float(edge_ratio, "edge_ratio"),
        integer(refine_rounds, "refine_rounds", minimum=0, maximum=1000),
    )
    return RansacResult(*out)


@dataclass(frozen=True)
class Sc2Result(RansacResult):
    """:func:`sc2`'s estimate (``iterations`` = hypotheses scored, one per seed) and what
    led to it: the seeds, best first; per seed its consensus set (seed first); the index of
    the winning seed (None when no set gave a valid fit); with ``alternatives``, the refitted
    runner-up hypotheses, each distinct from the winner and from those before it;
    ``sampled``: whether the sampled first pass was confident and kept (seeds and sets are
    then the sample's, as indices into all correspondences)."""

    seeds: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    consensus: list[list[int]] = field(default_factory=list)
    best: int | None = None
    alternatives: list[RansacResult] = field(default_factory=list)
    sampled: bool = False

    def with_fit(self, fit: RansacResult) -> Sc2Result:
        """This result with another fit's transform, inliers and scores (one of its
        ``alternatives``, say), and no alternatives of its own."""
        own = {f.name: getattr(fit, f.name) for f in fields(RansacResult)}
        return replace(self, **own, alternatives=[])


def sc2(
    src_points: Any,
    tgt_points: Any,
    correspondences: Any,
    *,
    distance: float = 0.05,
    compat_distance: float | None = None,
    nms_radius: float | None = None,
    seed_ratio: float = 0.2,
    k1: int = 30,
    k2: int = 20,
    power_iterations: int = 10,
    refine_rounds: int = 20,
    weighted_refit: bool = True,
    alternatives: int = 0,
    sample: int = 0,
    sample_inliers: int = 0,
) -> Sc2Result:
    """Spatial-compatibility estimation (SC²-PCR style; docs/estimation.md) on (K, 2)
    correspondences ``(source, target)``.

    Correspondences whose source and target edge lengths differ by less than
    ``compat_distance`` (default ``distance``) are compatible; seeds are the local maxima of
    the compatibility graph's leading eigenvector within ``nms_radius`` (default
    ``distance``), at most ``seed_ratio * K``; each seed grows a two-stage consensus set by
    second-order compatibility (``k1``, then ``k2`` members), fitted by weighted Kabsch;
    the hypothesis with the most inliers (residual < ``distance``) wins and is refitted
    on its inliers by SC²-PCR's post refinement (``weighted_refit``): each inlier weighted by
    ``1 / (1 + (r / distance)^2)`` of its residual, at most ``refine_rounds`` times, until the
    inlier count stops changing; ``weighted_refit=False`` refits unweighted ``refine_rounds``
    + 1 times, as :func:`ransac` does. Deterministic, no random choice; at most 40 000
    correspondences.

    ``alternatives``: also refit, the same way, up to this many runner-up hypotheses (most
    inliers first; at most ``4 * alternatives`` refits) whose rotation differs by at least
    5° or whose translation by at least ``2 * distance`` from the winner's and from each
    other's, for a caller that judges them by other evidence (the free-space search does).

    ``sample``: a first pass on a sample, the early stop of an easy set. When ``0 < sample``
    and ``K >= 2 * sample``, sc2 first runs on the ``sample`` correspondences ``floor(i * K
    / sample)``; when that winner has at least ``sample_inliers`` inliers among them, it and
    its runner-ups are refitted on all K and returned (``sampled=True``) without the K x K
    compatibility; otherwise the full run follows. 0 (the default): always the full run.
    """
    if not isinstance(weighted_refit, bool):
        raise TypeError(f"weighted_refit must be True or False, got {weighted_refit!r}")
    s, t = as_points(src_points, "src_points"), as_points(tgt_points, "tgt_points")
    corr = as_correspondences(correspondences)
    if len(corr) < 3:
        raise ValueError(f"sc2 needs at least 3 correspondences, got {len(corr)}")
    d = positive_float(distance, "distance")
    out = _native.sc2(
        s,
        t,
        corr,
        d,
        d if compat_distance is None else positive_float(compat_distance, "compat_distance"),
        d if nms_radius is None else positive_float(nms_radius, "nms_radius"),
        positive_float(seed_ratio, "seed_ratio"),
        integer(k1, "k1", minimum=3, maximum=1000),
        integer(k2, "k2", minimum=3, maximum=1000),
        integer(power_iterations, "power_iterations", minimum=1, maximum=1000),
        integer(refine_rounds, "refine_rounds", minimum=0, maximum=1000),
        weighted_refit,
        integer(alternatives, "alternatives", minimum=0, maximum=1000),
        integer(sample, "sample", minimum=0, maximum=40_000),
        integer(sample_inliers, "sample_inliers", minimum=0, maximum=40_000),
    )
    out, seeds, sets, best, alts, sampled = out
    return Sc2Result(
        *out,
        seeds=seeds,
        consensus=[list(x) for x in sets],
        best=best,
        alternatives=[RansacResult(*a) for a in alts],
        sampled=sampled,
    )


ESTIMATORS = ("ransac", "sc2")


def estimator(name: str) -> Callable[..., RansacResult]:
    """The estimator called ``name`` (one of :data:`ESTIMATORS`): :func:`ransac` or :func:`sc2`."""
    if name == "ransac":
        return ransac
    if name == "sc2":
        return sc2
    raise ValueError(f"estimator must be 'ransac' or 'sc2', got {name!r}")
