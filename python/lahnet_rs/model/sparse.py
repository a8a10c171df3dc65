"""Sparse convolution over kernel maps built by the Rust core (DESIGN.md §4.4).

Two implementations of one definition (``out[o] = Σ x[i] · weight[k]`` over the map's
pairs): on CPU float32/float64 tensors the Rust kernel (``lahnet_core::spconv``), which
sums each output row in place from pairs grouped by row (no scatter, no gathered copies);
elsewhere (CUDA, autocast dtypes) torch primitives, gather -> matmul -> scatter-add per
offset. ``BACKEND`` (or ``LAHNET_SPARSE=torch|rust``) forces one; tests hold them equal.

Both autograd Functions keep only the inputs for backward (plain autograd over the torch
ops would keep every offset's gathered rows: twice the peak memory). Weights are
``(K, C_in, C_out)``, slot ``k`` the kernel offset of a dense ``(k, k, k)`` weight, so
``weight[k] == dense_conv3d_weight[:, :, dx, dy, dz].T``.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import torch
from torch import nn

from .. import _native
from .plan import KernelMap, Occupancy

#: "auto": Rust on CPU float32/float64, torch otherwise; "torch" or "rust" forces one.
BACKEND = os.environ.get("LAHNET_SPARSE", "auto")
_RUST_DTYPES = (torch.float32, torch.float64)


class _SparseConv(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        feats: torch.Tensor,
        weight: torch.Tensor,
        src: torch.Tensor,
        dst: torch.Tensor,
        ptr: tuple[int, ...],
        n_out: int,
        identity: int,
    ) -> torch.Tensor:
        ctx.save_for_backward(feats, weight, src, dst)
        ctx.ptr, ctx.identity = ptr, identity
        if identity >= 0:  # the centre of a stride-1 map pairs every voxel with itself
            out = feats @ weight[identity]
        else:
            out = feats.new_zeros(n_out, weight.shape[2])
        for k in range(weight.shape[0]):
            s, e = ptr[k], ptr[k + 1]
            if k == identity or s == e:
                continue
            out.index_add_(0, dst[s:e], feats.index_select(0, src[s:e]) @ weight[k])
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        feats, weight, src, dst = ctx.saved_tensors
        ptr, identity = ctx.ptr, ctx.identity
        need_x, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad = grad.contiguous()
        gx = torch.zeros_like(feats) if need_x else None
        gw = torch.zeros_like(weight) if need_w else None
        for k in range(weight.shape[0]):
            s, e = ptr[k], ptr[k + 1]
            if s == e:
                continue
            if k == identity:
                g, x = grad, feats
                if gx is not None:
                    gx += g @ weight[k].T
            else:
                g = grad.index_select(0, dst[s:e])
                x = feats.index_select(0, src[s:e])
                if gx is not None:
                    gx.index_add_(0, src[s:e], g @ weight[k].T)
            if gw is not None:
                gw[k] = x.T @ g
        return gx, gw, None, None, None, None, None


class _RustSparseConv(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        feats: torch.Tensor,
        weight: torch.Tensor,
        cmap: Any,
        transpose: bool,
        symmetric: bool,
    ) -> torch.Tensor:
        ctx.save_for_backward(feats, weight)
        ctx.cmap, ctx.transpose, ctx.symmetric = cmap, transpose, symmetric
        # A transposed conv's rows are the map's (fine) inputs.
        out = _native.conv_apply(_np(feats), _np(weight), cmap, by_input=transpose)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        feats, weight = ctx.saved_tensors
        g = _np(grad)
        gx = gw = None
        if ctx.needs_input_grad[0]:  # the same kernel, rows and weights transposed
            if ctx.symmetric:
                # A stride-1 map is its own transpose with offset k <-> K-1-k: pair (i, o)
                # at k is pair (o, i) at K-1-k. So the forward pairs serve, weights flipped.
                wt = _np(weight.flip(0).transpose(1, 2))
                gx = torch.from_numpy(_native.conv_apply(g, wt, ctx.cmap))
            else:
                wt = _np(weight.transpose(1, 2))
                by_input = not ctx.transpose
                gx = torch.from_numpy(_native.conv_apply(g, wt, ctx.cmap, by_input=by_input))
        if ctx.needs_input_grad[1]:
            gw = torch.from_numpy(
                _native.conv_weight_grad(_np(feats), g, ctx.cmap, transposed=ctx.transpose)
            )
        return gx, gw, None, None, None


def _np(t: torch.Tensor) -> Any:
    return t.detach().contiguous().numpy()


def _native_map(kmap: KernelMap) -> Any:
    """The map's Rust form, built once per map (kept in the map's cache)."""
    cmap = kmap.cache.get("native")
    if cmap is None:
        cmap = _native.conv_map(
            _np(kmap.input) if isinstance(kmap.input, torch.Tensor) else kmap.input,
            _np(kmap.output) if isinstance(kmap.output, torch.Tensor) else kmap.output,
            np.asarray(kmap.ptr, dtype=np.int64),
            kmap.n_in,
            kmap.n_out,
        )
        kmap.cache["native"] = cmap
    return cmap


def _use_rust(feats: torch.Tensor, weight: torch.Tensor) -> bool:
    if BACKEND == "torch":
        return False
    ok = (
        feats.device.type == "cpu"
        and feats.dtype in _RUST_DTYPES
        and weight.dtype == feats.dtype
        and not torch.is_autocast_enabled("cpu")
    )
    if BACKEND == "rust" and not ok:
        raise ValueError("the Rust sparse convolution needs CPU float32/float64 tensors")
    return ok


def sparse_conv(
    feats: torch.Tensor, weight: torch.Tensor, kmap: KernelMap, *, transpose: bool = False
) -> torch.Tensor:
    """Applies ``weight`` (K, C_in, C_out) along ``kmap``; ``transpose`` runs a stride-2 map
    backwards (coarse -> fine), the transposed convolution."""
    if not isinstance(kmap.input, torch.Tensor) or kmap.input.device != feats.device:
        kmap = kmap.to(feats.device)
    if weight.shape[0] != kmap.volume:
        raise ValueError(f"weight has {weight.shape[0]} offsets, the map {kmap.volume}")
    if transpose:
        src, dst, n_in, n_out = kmap.output, kmap.input, kmap.n_out, kmap.n_in
    else:
        src, dst, n_in, n_out = kmap.input, kmap.output, kmap.n_in, kmap.n_out
    if feats.shape[0] != n_in:
        raise ValueError(f"features have {feats.shape[0]} rows, the map expects {n_in}")
    if _use_rust(feats, weight):
        symmetric = kmap.submanifold and not transpose
        return _RustSparseConv.apply(feats, weight, _native_map(kmap), transpose, symmetric)
    identity = kmap.volume // 2 if kmap.submanifold and not transpose else -1
    kind = feats.device.type
    if torch.is_autocast_enabled(kind):
        # Mixed precision: run the whole gather-matmul-scatter in the autocast dtype (the
        # Function's own ops run with autocast off, so index_add_ sees matching dtypes).
        dt = torch.get_autocast_dtype(kind)
        with torch.autocast(kind, enabled=False):
            return _SparseConv.apply(
                feats.to(dt), weight.to(dt), src, dst, kmap.ptr, n_out, identity
            )
    return _SparseConv.apply(feats, weight, src, dst, kmap.ptr, n_out, identity)


class _RustOccupancyConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, wsum: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(bits)
        ctx.volume = wsum.shape[0]
        b = bits.contiguous().numpy().view(np.uint64)
        return torch.from_numpy(_native.occupancy_conv(b, _np(wsum)))

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        (bits,) = ctx.saved_tensors
        b = bits.contiguous().numpy().view(np.uint64)
        return torch.from_numpy(_native.occupancy_grad(b, _np(grad), ctx.volume)), None


def occupancy_conv(weight: torch.Tensor, occ: Occupancy) -> torch.Tensor:
    """The convolution of an all-ones input along ``occ``: ``out[v] = Σ_{k occupied}
    Σ_c weight[k, c]`` (FCGF's first layer sees constant features), from the occupancy
    mask instead of one index pair per neighbour. Equals ``sparse_conv(ones, weight,
    conv1_map)``."""
    if weight.shape[0] != occ.volume:
        raise ValueError(f"weight has {weight.shape[0]} offsets, the mask {occ.volume}")
    wsum = weight.sum(1)  # (K, C_out): every input channel is 1
    bits = occ.bits if occ.bits.device == weight.device else occ.bits.to(weight.device)
    if _use_rust(wsum, wsum):
        return _RustOccupancyConv.apply(wsum, bits)
    dense = Occupancy(bits, occ.kernel_size).dense(wsum.dtype)
    return dense @ wsum


class SparseConv(nn.Module):
    """A sparse 3D convolution (no bias unless asked): stride 1 on a level's own voxels,
    stride 2 down a level, or (``transpose``) stride 2 up a level."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        *,
        bias: bool = False,
        transpose: bool = False,
    ) -> None:
        super().__init__()
        self.kernel_size, self.transpose = kernel_size, transpose
        volume = kernel_size**3
        self.weight = nn.Parameter(torch.empty(volume, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        # He init over the receptive field (fan_in = K * C_in), as for a dense conv.
        nn.init.normal_(self.weight, std=math.sqrt(2.0 / (volume * in_channels)))

    def forward(self, x: torch.Tensor, kmap: KernelMap) -> torch.Tensor:
        if kmap.kernel_size != self.kernel_size:
            raise ValueError(f"a {self.kernel_size}-kernel conv got a {kmap.kernel_size} map")
        out = sparse_conv(x, self.weight, kmap, transpose=self.transpose)
        return out + self.bias if self.bias is not None else out

    def forward_ones(self, occ: Occupancy) -> torch.Tensor:
        """This convolution of an all-ones input (see :func:`occupancy_conv`)."""
        if occ.kernel_size != self.kernel_size:
            raise ValueError(f"a {self.kernel_size}-kernel conv got a {occ.kernel_size} mask")
        out = occupancy_conv(self.weight, occ)
        return out + self.bias if self.bias is not None else out

    def extra_repr(self) -> str:
        _, cin, cout = self.weight.shape
        kind = ", transpose" if self.transpose else ""
        return f"{cin}, {cout}, kernel_size={self.kernel_size}{kind}"


class VoxelBatchNorm(nn.BatchNorm1d):
    """Batch norm over active voxels: BatchNorm1d on the (N, C) feature matrix. Under
    torch.distributed with several processes, training statistics are all-reduced across
    them (differentiably), so a distributed batch normalises exactly like the combined batch
    on one process; torch's SyncBatchNorm would do this but refuses CPU tensors."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        import torch.distributed as dist

        if not (
            self.training
            and dist.is_available()
            and dist.is_initialized()
            and dist.get_world_size() > 1
        ):
            return super().forward(x)
        from torch.distributed.nn.functional import all_reduce

        c = x.shape[1]
        local = torch.cat([x.sum(0), (x * x).sum(0), x.new_tensor([float(x.shape[0])])])
        total = all_reduce(local)
        n = total[-1]
        mean = total[:c] / n
        var = (total[c : 2 * c] / n - mean * mean).clamp(min=0)
        if self.track_running_stats and self.running_mean is not None:
            with torch.no_grad():
                m = self.momentum if self.momentum is not None else 0.1
                unbiased = var * n / (n - 1).clamp(min=1)
                self.running_mean.mul_(1 - m).add_(m * mean.to(self.running_mean.dtype))
                self.running_var.mul_(1 - m).add_(m * unbiased.to(self.running_var.dtype))
                self.num_batches_tracked += 1
        y = (x - mean) * torch.rsqrt(var + self.eps)
        return y * self.weight + self.bias if self.affine else y


def batch_norm(channels: int, momentum: float = 0.05) -> nn.BatchNorm1d:
    """Batch norm over active voxels (FCGF's bn_momentum 0.05)."""
    return VoxelBatchNorm(channels, momentum=momentum)
