"""Registration metrics, as the published protocols compute them.

References (details in the project's protocol notes): RRE/RTE as in Predator and
GeoTransformer; inlier ratio with tau1 = 0.1 m and feature-match recall with tau2 = 5 %
(FCGF's ``>=``); the 3DMatch toolbox's registration error from ``gt.info``
(``mrEvaluateRegistration.m``): ``p = er^T Sigma er / Sigma(1,1)`` with
``er = [dt; q_xyz(dR)]`` for ``dT = T_gt^-1 T_est``, registered if ``p <= 0.04``
(RMSE <= 0.2 m), over pairs with ``j - i > 1``, averaged per scene; KITTI success as
RTE < 2 m and RRE < 5 degrees.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ._validate import as_points, number, positive_float
from .correspond import _numeric, as_transform, check_rotation
from .ransac import as_correspondences


def _rotation(t: Any, name: str = "rotation") -> npt.NDArray[np.float64]:
    arr = np.asarray(t)
    if arr.shape == (4, 4):
        return as_transform(arr, name)[:3, :3]
    if arr.shape != (3, 3):
        raise ValueError(f"{name}: expected a (3, 3) rotation or (4, 4) transform, got {arr.shape}")
    r = np.asarray(arr, dtype=np.float64)
    if not np.isfinite(r).all():
        raise ValueError(f"{name} must be finite")
    check_rotation(r, name)
    return r


def rre(t_est: Any, t_gt: Any) -> float:
    """Relative rotation error in degrees: ``arccos((tr(R_est^T R_gt) - 1) / 2)``."""
    r = _rotation(t_est, "t_est").T @ _rotation(t_gt, "t_gt")
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def rte(t_est: Any, t_gt: Any) -> float:
    """Relative translation error in metres: ``|t_est - t_gt|``."""
    a, b = as_transform(t_est, "t_est"), as_transform(t_gt, "t_gt")
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


def inlier_ratio(src: Any, tgt: Any, correspondences: Any, t_gt: Any, tau1: float = 0.1) -> float:
    """Share of correspondences with ``|R_gt p + t_gt - q| < tau1`` (0 for none)."""
    corr = as_correspondences(correspondences)
    as_points(src, "src"), as_points(tgt, "tgt")  # shape and dtype checks
    s, t = np.asarray(src, dtype=np.float64), np.asarray(tgt, dtype=np.float64)
    tau1 = positive_float(tau1, "tau1")
    if not (np.isfinite(s).all() and np.isfinite(t).all()):
        raise ValueError("inlier_ratio: src and tgt must be finite (NaN or Inf found)")
    if len(corr) == 0:
        return 0.0
    if corr[:, 0].max() >= len(s) or corr[:, 1].max() >= len(t):
        raise ValueError("correspondence index out of range")
    g = as_transform(t_gt, "t_gt")
    moved = s[corr[:, 0]] @ g[:3, :3].T + g[:3, 3]
    return float(np.mean(np.linalg.norm(moved - t[corr[:, 1]], axis=1) < tau1))


def feature_match_recall(inlier_ratios: Sequence[float], tau2: float = 0.05) -> float:
    """Share of pairs whose inlier ratio is at least ``tau2`` (FCGF's ``>=``)."""
    ir = _numeric(inlier_ratios, "inlier_ratios")  # complex or object: refused, not cast
    if ir.ndim != 1:
        raise ValueError(f"inlier_ratios must be a flat sequence, got shape {ir.shape}")
    if not (np.isfinite(ir).all() and ((ir >= 0) & (ir <= 1)).all()):
        raise ValueError("inlier_ratios must lie in [0, 1] (NaN or out-of-range value found)")
    tau2 = number(tau2, "tau2")
    if not 0 <= tau2 <= 1:
        raise ValueError(f"tau2 must be in [0, 1], got {tau2}")
    return float(np.mean(ir >= tau2)) if ir.size else 0.0


def quaternion(r: Any) -> npt.NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) of a rotation matrix with ``w >= 0`` (nibabel's
    ``mat2quat`` convention, which the Predator/GeoTransformer ports of the toolbox use)."""
    m = _rotation(r)
    # Bar-Itzhack: the eigenvector of the largest eigenvalue of K (robust for any angle).
    k = (
        np.array(
            [
                [m[0, 0] - m[1, 1] - m[2, 2], 0, 0, 0],
                [m[0, 1] + m[1, 0], m[1, 1] - m[0, 0] - m[2, 2], 0, 0],
                [m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], m[2, 2] - m[0, 0] - m[1, 1], 0],
                [
                    m[2, 1] - m[1, 2],
                    m[0, 2] - m[2, 0],
                    m[1, 0] - m[0, 1],
                    m[0, 0] + m[1, 1] + m[2, 2],
                ],
            ]
        )
        / 3.0
    )
    vals, vecs = np.linalg.eigh(k)
    x, y, z, w = vecs[:, np.argmax(vals)]
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def registration_error_3dmatch(t_est: Any, t_gt: Any, info: Any) -> float:
    """The toolbox's ``p = er^T Sigma er / Sigma(1,1)`` (a squared error, m^2)."""
    a, g = as_transform(t_est, "t_est"), as_transform(t_gt, "t_gt")
    sigma = _numeric(info, "info")
    if sigma.shape != (6, 6):
        raise ValueError(f"info must have shape (6, 6), got {sigma.shape}")
    d = np.linalg.inv(g) @ a
    er = np.concatenate([d[:3, 3], quaternion(d[:3, :3])[1:]])
    return float(er @ sigma @ er / sigma[0, 0])


def rmse_3dmatch(t_est: Any, t_gt: Any, info: Any) -> float:
    """The official 3DMatch RMSE estimate, ``sqrt(p)``; a pair is registered at <= 0.2 m."""
    return float(np.sqrt(max(registration_error_3dmatch(t_est, t_gt, info), 0.0)))


def registration_recall(
    scenes: Sequence[str],
    i: Sequence[int],
    j: Sequence[int],
    rmse: Sequence[float],
    threshold: float = 0.2,
) -> tuple[float, dict[str, float]]:
    """Scene-averaged registration recall over the non-consecutive pairs (``j - i > 1``),
    as the toolbox: per scene good / evaluated pairs, then the mean over scenes."""
    good: dict[str, int] = defaultdict(int)
    total: dict[str, int] = defaultdict(int)
    for scene, a, b, e in zip(scenes, i, j, rmse, strict=True):
        if b - a > 1:
            total[scene] += 1
            good[scene] += bool(e <= threshold)
    per_scene = {s: good[s] / total[s] for s in total}
    return (float(np.mean(list(per_scene.values()))) if per_scene else 0.0), per_scene


def kitti_success(t_est: Any, t_gt: Any, max_rte: float = 2.0, max_rre: float = 5.0) -> bool:
    """FCGF's KITTI criterion: RTE < 2 m and RRE < 5 degrees."""
    return rte(t_est, t_gt) < max_rte and rre(t_est, t_gt) < max_rre
