"""Batch norm folded into the convolution before it, for inference.

In eval mode a batch norm is an affine map per channel, ``y = s * x + t`` with
``s = gamma / sqrt(var + eps)`` and ``t = beta - mean * s``; after a convolution it equals the
convolution with weights scaled by ``s`` (per output channel) and bias ``t``. The folded
copy runs one op fewer per convolution and gives the same features (to float rounding).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import TYPE_CHECKING

import torch
from torch import nn

from .backbone import BasicBlock, Stage
from .sparse import SparseConv

if TYPE_CHECKING:
    from .lahnet import LAHNet


def _fold(conv: SparseConv, bn: nn.BatchNorm1d) -> None:
    assert bn.running_var is not None and bn.running_mean is not None
    scale = torch.rsqrt(bn.running_var + bn.eps)
    if bn.affine:
        scale = scale * bn.weight
    shift = -bn.running_mean * scale
    if bn.affine:
        shift = shift + bn.bias
    if conv.bias is not None:
        shift = shift + conv.bias * scale
    conv.weight = nn.Parameter(conv.weight * scale, requires_grad=False)
    conv.bias = nn.Parameter(shift, requires_grad=False)


def fold_batch_norm(model: LAHNet) -> LAHNet:
    """An eval-mode copy of ``model`` with every convolution's batch norm folded into it."""
    cache = model.__dict__.pop("_folded", None)  # never copy an older folded copy
    try:
        folded = copy.deepcopy(model).eval()
    finally:
        if cache is not None:
            model.__dict__["_folded"] = cache
    with torch.no_grad():
        for mod in folded.modules():
            if isinstance(mod, Stage):
                _fold(mod.conv, mod.norm)
                mod.norm = nn.Identity()
            elif isinstance(mod, BasicBlock):
                _fold(mod.conv1, mod.norm1)
                _fold(mod.conv2, mod.norm2)
                mod.norm1, mod.norm2 = nn.Identity(), nn.Identity()
    for p in folded.parameters():
        p.requires_grad_(False)
    return folded


def _key(model: nn.Module) -> tuple[int, ...]:
    # In-place updates (optimiser steps, load_state_dict) bump a tensor's version.
    ts = list(model.parameters()) + list(model.buffers())
    return tuple(v for t in ts for v in (t.data_ptr(), t._version))


def inference_model(model: LAHNet) -> LAHNet:
    """The folded copy of ``model``, rebuilt only when its weights or buffers changed."""
    key = _key(model)
    cached = model.__dict__.get("_folded")
    if cached is None or cached[0] != key or cached[1].device != model.device:
        cached = (key, fold_batch_norm(model))
        model.__dict__["_folded"] = cached  # not a submodule: kept out of state_dict
    return cached[1]


@contextlib.contextmanager
def inference_threads(model: LAHNet) -> Iterator[None]:
    """Inference of a convolution-only model on the CPU's Rust kernels runs torch on one
    thread: its remaining ops (adds, ReLUs) are small, and its OpenMP workers spin after
    each op on the cores the rayon workers need (the shipped model at 2.5 cm: 0.154-0.170 s
    with two torch threads, 0.106-0.137 s with one; docs/performance.md). Transformers keep
    torch's setting: their attention is torch's own arithmetic."""
    from .sparse import BACKEND

    conv_only = not model.gt and model.it is None
    n = torch.get_num_threads()
    if model.device.type != "cpu" or BACKEND == "torch" or not conv_only or n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
