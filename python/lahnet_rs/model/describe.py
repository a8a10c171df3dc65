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


def extract_features(
    model: Any,
    source: Any,
    target: Any,
    *,
    voxel_size: float = 0.025,
    device: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Voxelises both clouds, builds their plans and describes them: on the CPU without
    transformers through :class:`ConvNet`, else the torch model under
    ``torch.inference_mode``; batch norm folded into the convolutions either way.

    Returns ``(src_voxels, src_feats, tgt_voxels, tgt_feats)`` as numpy: the kept points
    (K, 3) float32 (first point of each voxel) and their (K, 32) float32 features.
    """
    from .._validate import as_device, as_points

    if device is not None:
        model = model.to(device if isinstance(model, ConvNet) else as_device(device))
    pts, plans = [], []
    for cloud in (source, target):
        p = as_points(cloud)
        coords, index = voxelize(p, voxel_size)
        pts.append(p[index])
        plans.append(model.plan(coords))
    fp, fq = describe_plans(model, plans, [(0, 1)])
    return pts[0], fp, pts[1], fq
