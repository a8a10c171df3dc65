"""Test-time rotation search: learned descriptors that are not fully rotation invariant
match best when both clouds share an orientation, so the source is described under a few
candidate rotations and the candidate whose matches agree best (inliers of a RANSAC on its
mutual matches) supplies the source features. No ground truth is used.

Why about the camera's y axis: 3DMatch fragments are in the frame of a handheld RGB-D
camera held roughly upright, so gravity is close to the camera's -y axis and the relative
rotation of two fragments is mostly a yaw about y (on the dev-train pairs, the residual
rotation left after the best yaw is 14.5° median, 28° at the 90th percentile;
docs/evaluation.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validate import integer

#: Candidates of ``register`` and ``lahnet evaluate`` (indoors): 30° yaw steps, so some
#: candidate is within 15° of the true yaw, inside what the descriptors tolerate.
DEFAULT_ROTATION_SEARCH = 12


def yaw_rotations(steps: int, axis: int = 1) -> np.ndarray:
    """(steps, 3, 3) rotations by ``2 pi k / steps`` about coordinate ``axis``; the first
    is the identity."""
    steps = integer(steps, "rotation_search", minimum=1, maximum=360)
    axis = integer(axis, "up_axis", minimum=0, maximum=2)
    out = np.tile(np.eye(3), (steps, 1, 1))
    i, j = [a for a in range(3) if a != axis]
    for k in range(steps):
        t = 2 * np.pi * k / steps
        c, s = np.cos(t), np.sin(t)
        out[k, i, i], out[k, i, j], out[k, j, i], out[k, j, j] = c, -s, s, c
    return out


@dataclass
class SearchResult:
    """The chosen candidate: source voxels (in the source's own frame) and features, the
    target's, the index of the rotation and every candidate's score."""

    src_points: np.ndarray
    src_features: np.ndarray
    tgt_points: np.ndarray
    tgt_features: np.ndarray
    index: int
    scores: list[int]


def _features(model: Any, clouds: list[np.ndarray], voxel_size: float, partner: int):
    """Voxels and features of every cloud; with an Interaction Transformer each cloud is
    paired with cloud ``partner`` (the target), else all run as one batch of clouds."""
    import torch

    from .geometry import voxelize
    from .model.fold import inference_model
    from .model.plan import collate_plans

    pts, plans = [], []
    for p in clouds:
        coords, index = voxelize(p, voxel_size)
        pts.append(p[index])
        plans.append(model.plan(coords))
    net = inference_model(model)
    with torch.inference_mode():
        batch = collate_plans(plans, net.device)
        pairs = [(i, partner) for i in range(len(clouds)) if i != partner] if net.it else ()
        feats = batch.split(net.forward_batch(batch, pairs))
    return pts, [f.float().cpu().numpy() for f in feats]


def search(
    model: Any,
    source: np.ndarray,
    target: np.ndarray,
    *,
    voxel_size: float,
    steps: int = 12,
    num_points: int = 5000,
    distance: float | None = None,
    seed: int = 0,
    axis: int = 1,
    device: Any = None,
) -> SearchResult:
    """Describes ``source`` under ``steps`` yaw rotations (:func:`yaw_rotations`) and keeps
    the candidate with the most RANSAC inliers among the mutual matches of ``num_points``
    sampled voxels per cloud (``distance``: 2 voxels). ``steps=1`` is plain extraction;
    ``axis`` is the up axis of the clouds' frames (1: y, a camera's; 2: z, a LiDAR's)."""
    from ._validate import as_device
    from .correspond import mutual_matches
    from .model import extract_features
    from .ransac import ransac

    if device is not None:
        model = model.to(as_device(device))
    rots = yaw_rotations(steps, axis)
    if len(rots) == 1:  # nothing to choose: the plain pipeline
        sp, sf, tp, tf = extract_features(model, source, target, voxel_size=voxel_size)
        return SearchResult(sp, sf, tp, tf, 0, [0])
    src = np.asarray(source, np.float32)
    clouds = [(src @ r.T).astype(np.float32) for r in rots] + [np.asarray(target, np.float32)]
    pts, feats = _features(model, clouds, voxel_size, partner=len(rots))
    tp, tf = pts[-1], feats[-1]
    d = 2 * voxel_size if distance is None else float(distance)
    rng = np.random.default_rng([seed, 7])
    ti = rng.choice(len(tp), min(num_points, len(tp)), replace=False)
    scores = []
    for k in range(len(rots)):
        si = rng.choice(len(pts[k]), min(num_points, len(pts[k])), replace=False)
        c = mutual_matches(feats[k][si], tf[ti])
        if len(c) < 3:
            scores.append(0)
            continue
        c = np.stack([si[c[:, 0]], ti[c[:, 1]]], 1)
        r = ransac(pts[k], tp, c, distance=d, max_iterations=10_000, seed=seed + k)
        scores.append(int(r.inliers.sum()))
    best = int(np.argmax(scores))
    # back to the source's own frame: x = R^T x' for the rotated copy x' = R x
    sp = (pts[best] @ rots[best]).astype(np.float32)
    return SearchResult(sp, feats[best], tp, tf, best, scores)
