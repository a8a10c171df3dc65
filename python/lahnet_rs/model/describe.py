"""Features of whole clouds at inference, by whichever network fits: the torch-free
:class:`.engine.ConvNet` for a convolution-only model on the CPU, else the torch model
(transformers, a GPU, or ``LAHNET_SPARSE=torch``) with batch norm folded in."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..geometry import voxelize
from .engine import ConvNet
from .plan import GeometryPlan


def cpu_engine(model: Any) -> ConvNet | None:
    """``model`` itself when it is a :class:`ConvNet`; for a torch ``LAHNet`` without
    transformers on the CPU, its weights as a ConvNet (rebuilt only when they changed);
    else None (the torch path)."""
    if isinstance(model, ConvNet):
        return model
    from . import sparse
    from .fold import _key

    if not ConvNet.supports(model.config) or model.device.type != "cpu":
        return None
    if sparse.BACKEND == "torch":
        return None
    key = _key(model)
    cached = model.__dict__.get("_engine")
    if cached is None or cached[0] != key:
        cached = (key, ConvNet.from_model(model))
        model.__dict__["_engine"] = cached  # not a submodule: kept out of state_dict
    return cached[1]


def describe_plans(
    model: Any, plans: Sequence[GeometryPlan], pairs: Sequence[tuple[int, int]] = ()
) -> list[np.ndarray]:
    """(N_0, out) float32 features of each plan's cloud, run as one batch; ``pairs`` are the
    (source, target) clouds an Interaction Transformer connects."""
    engine = cpu_engine(model)
    if engine is not None:
        return engine.describe(plans)
    import torch

    from .fold import inference_model, inference_threads
    from .plan import collate_plans

    net = inference_model(model)
    with torch.inference_mode(), inference_threads(net):
        batch = collate_plans(plans, net.device)
        out = net.forward_batch(batch, pairs)
        return [f.float().cpu().numpy() for f in batch.split(out)]


#: Grid offsets (in voxels, every axis) of ``grids`` = 1 and 2.
GRID_OFFSETS = {1: (0.0,), 2: (0.0, 0.5)}
GRIDS = tuple(GRID_OFFSETS)


def check_grids(grids: Any) -> int:
    if isinstance(grids, bool) or grids not in GRID_OFFSETS:
        raise ValueError(f"grids must be one of {GRIDS}, got {grids!r}")
    return int(grids)


def to_device(model: Any, device: Any) -> Any:
    """``model`` on ``device`` (a ConvNet refuses any but the CPU; a torch model's device
    name is checked first)."""
    if device is None:
        return model
    if isinstance(model, ConvNet):
        return model.to(device)
    from .._validate import as_device

    return model.to(as_device(device))


def describe_clouds(
    model: Any,
    clouds: Sequence[np.ndarray],
    voxel_size: float,
    pairs: Sequence[tuple[int, int]] = (),
    grids: int = 1,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each cloud's kept voxel points (the first point of each voxel) and their features,
    every cloud in one batch. With ``grids=2`` a point's feature is the mean of its voxel's
    and of its voxel's in the grid offset by half a voxel along every axis (then unit norm
    again, for a normalising model): the voxels' quantisation averaged out (docs/evaluation.md,
    "Two voxel grids")."""
    offsets = GRID_OFFSETS[check_grids(grids)]
    pts, plans, rows = [], [], []
    done: dict[tuple[int, float], tuple[Any, Any]] = {}  # a cloud listed twice: planned once
    for off in offsets:
        for i, cloud in enumerate(clouds):
            key = (id(cloud), off)
            if key not in done:
                c = np.asarray(cloud, dtype=np.float32)
                shift = np.float32(off * voxel_size)
                coords, index = voxelize(c + shift if off else c, voxel_size)
                # the kept points, shifted by the same float32 add as the cloud was
                extra = _rows_of(coords, pts[i] + shift, voxel_size) if off else c[index]
                done[key] = (model.plan(coords), extra)
            plan, extra = done[key]
            plans.append(plan)
            (pts if not off else rows).append(extra)
    m = len(clouds)
    every = [(a + g * m, b + g * m) for g in range(len(offsets)) for a, b in pairs]
    feats = describe_plans(model, plans, every)
    if len(offsets) == 1:
        return pts, feats
    out = []
    for i in range(m):
        f = feats[i] + feats[m + i][rows[i]]
        if model.config.normalize:
            f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
        else:
            f *= 0.5
        out.append(np.ascontiguousarray(f, dtype=np.float32))
    return pts, out


def _rows_of(coords: np.ndarray, points: np.ndarray, voxel_size: float) -> np.ndarray:
    """The row of ``coords`` (unique voxels) holding each point, by the voxel grid's own
    ``floor(p / v)`` in float64 (every point lies in one of them)."""
    keys = np.floor(points.astype(np.float64) / voxel_size).astype(np.int64)
    have = coords.astype(np.int64)
    lo = have.min(0)
    span = have.max(0) - lo + 1
    if ((keys < lo) | (keys >= lo + span)).any():
        raise AssertionError("a kept point lies outside the offset grid's voxels")
    if float(np.prod(span.astype(np.float64))) < 2.0**62:  # one int64 per voxel
        scale = np.array([span[1] * span[2], span[2], 1], np.int64)
        have_k, keys_k = (have - lo) @ scale, (keys - lo) @ scale
    else:  # rows of a joint unique
        _, inv = np.unique(np.concatenate([have, keys]), axis=0, return_inverse=True)
        inv = inv.ravel()
        have_k, keys_k = inv[: len(have)], inv[len(have) :]
    order = np.argsort(have_k, kind="stable")
    pos = order[np.minimum(np.searchsorted(have_k[order], keys_k), len(have_k) - 1)]
    if not np.array_equal(have_k[pos], keys_k):
        raise AssertionError("a kept point's voxel is missing from the offset grid")
    return pos


def extract_features(
    model: Any,
    source: Any,
    target: Any,
    *,
    voxel_size: float = 0.025,
    device: Any = None,
    grids: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Voxelises both clouds, builds their plans and describes them: on the CPU without
    transformers through :class:`ConvNet`, else the torch model under
    ``torch.inference_mode``; batch norm folded into the convolutions either way.
    ``grids=2`` averages every feature over two voxel grids (:func:`describe_clouds`).

    Returns ``(src_voxels, src_feats, tgt_voxels, tgt_feats)`` as numpy: the kept points
    (K, 3) float32 (first point of each voxel) and their (K, 32) float32 features.
    """
    from .._validate import as_points

    model = to_device(model, device)
    clouds = [as_points(c) for c in (source, target)]
    (sp, tp), (sf, tf) = describe_clouds(model, clouds, voxel_size, [(0, 1)], grids)
    return sp, sf, tp, tf
