"""The geometry plan of a cloud (built by the Rust core) and its batched torch form.

A :class:`GeometryPlan` holds numpy arrays for one cloud, so it can be built in a
DataLoader worker and pickled to the main process. :func:`collate_plans` concatenates
several clouds into one :class:`BatchPlan` of torch tensors on a device, offsetting every
index by the cloud's start at its level, so the network runs on all clouds at once.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .. import _native
from .._validate import as_device, integer
from ..geometry import DEFAULT_SCHEME, MAX_BINS, MAX_ROUNDS, MAX_WINDOW_SIZE, SCHEMES

if TYPE_CHECKING:  # torch is imported where a torch form is built (CPU inference needs none)
    import torch

I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class KernelMap:
    """The (input, output) voxel pairs of one convolution, grouped by kernel offset:
    offset ``k`` owns ``input[ptr[k]:ptr[k+1]]`` (see ``rust/lahnet-core/src/kernel_map.rs``
    for the offset order, that of a dense ``(k, k, k)`` weight)."""

    kernel_size: int
    input: Any  # (P,) int64, numpy or torch
    output: Any
    ptr: tuple[int, ...]
    n_in: int
    n_out: int
    #: A stride-1 map: its centre offset pairs every voxel with itself, in order.
    submanifold: bool = False
    #: Derived forms of the map (e.g. the Rust sparse convolution's), built on first use.
    cache: dict[str, Any] = field(default_factory=dict, init=False, compare=False, repr=False)

    @staticmethod
    def from_native(d: dict[str, Any], submanifold: bool) -> KernelMap:
        return KernelMap(
            kernel_size=int(d["kernel_size"]),
            input=d["input"],
            output=d["output"],
            ptr=tuple(int(p) for p in d["ptr"]),
            n_in=int(d["n_in"]),
            n_out=int(d["n_out"]),
            submanifold=submanifold,
        )

    @property
    def volume(self) -> int:
        return self.kernel_size**3

    def to(self, device: torch.device | str) -> KernelMap:
        """The map with torch index tensors on ``device``."""
        import torch

        def conv(a: Any) -> torch.Tensor:
            return (torch.from_numpy(a) if isinstance(a, np.ndarray) else a).to(device)

        return replace(self, input=conv(self.input), output=conv(self.output))


@dataclass(frozen=True)
class GeometryPlan:
    """Everything the network needs that depends only on the voxel coordinates of one cloud.

    Attributes:
        coords: per level ``l``, (N_l, 3) int32 voxel coordinates at stride ``2**l``
            (level 0 in input order, coarser levels sorted).
        parents: per level ``l < L-1``, (N_l,) int64 index of the level ``l+1`` parent.
        occupancy: (N_0, ceil(k^3 / 64)) int64 words, the first convolution's neighbourhood
            mask at level 0 (bit ``k`` set when offset ``k`` is a voxel): all a convolution of
            the network's constant input needs.
        conv1: the first convolution's pair map at level 0, when built (``conv1_map=True``).
        sub3: per level, the 3x3x3 stride-1 map.
        down: per level ``l < L-1``, the stride-2 map from level ``l`` to ``l+1``.
        windows: ``(level, size) -> (W, size)`` int64 window index, -1 padded.
    """

    coords: list[npt.NDArray[np.int32]]
    parents: list[I64]
    occupancy: I64
    conv1: KernelMap | None
    sub3: list[KernelMap]
    down: list[KernelMap]
    windows: dict[tuple[int, int], I64]
    conv1_kernel: int = 7

    @property
    def num_levels(self) -> int:
        return len(self.coords)


def _window_spec(w: Any) -> tuple[int, int]:
    if not isinstance(w, (tuple, list)) or len(w) != 2:
        raise TypeError(f"each window must be a (level, size) pair, got {w!r}")
    return (
        integer(w[0], "window level", minimum=0, maximum=7),
        integer(w[1], "window size", minimum=1, maximum=MAX_WINDOW_SIZE),
    )


def geometry_plan(
    coords: Any,
    *,
    levels: int = 4,
    conv1_kernel: int = 7,
    windows: Sequence[tuple[int, int]] = ((1, 128), (3, 64), (3, 32)),
    scheme: str = DEFAULT_SCHEME,
    bins: int = 64,
    rounds: int = 4,
    seed: int = 0,
    conv1_map: bool = False,
) -> GeometryPlan:
    """Builds the plan of one cloud from its unique integer voxel coordinates (N, 3).
    ``conv1_map`` also builds the first convolution's pair map (for a general input; the
    network's constant input needs only the occupancy mask)."""
    arr = np.asarray(coords)
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"voxel coordinates must be integers, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"voxel coordinates must have shape (N, 3), got {arr.shape}")
    if arr.size and (arr.min() < -(2**29) or arr.max() >= 2**29):
        raise ValueError("voxel coordinates must lie within ±2^29 (is the voxel size too small?)")
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    specs = [_window_spec(w) for w in windows]
    d = _native.geometry_plan(
        np.ascontiguousarray(arr, dtype=np.int32),
        integer(levels, "levels", minimum=1, maximum=8),
        integer(conv1_kernel, "conv1_kernel", minimum=1, maximum=15),
        bool(conv1_map),
        specs,
        scheme,
        integer(bins, "bins", minimum=2, maximum=MAX_BINS),
        integer(rounds, "rounds", minimum=1, maximum=MAX_ROUNDS),
        integer(seed, "seed", minimum=0, maximum=(1 << 64) - 1),
    )
    return GeometryPlan(
        coords=list(d["coords"]),
        parents=list(d["parents"]),
        occupancy=d["occupancy"],
        conv1=None if d["conv1"] is None else KernelMap.from_native(d["conv1"], True),
        sub3=[KernelMap.from_native(m, True) for m in d["sub3"]],
        down=[KernelMap.from_native(m, False) for m in d["down"]],
        windows={(int(w["level"]), int(w["size"])): w["index"] for w in d["windows"]},
        conv1_kernel=conv1_kernel,
    )


def plan_for(config: Any, coords: Any) -> GeometryPlan:
    """The plan a network configuration (``LAHNetConfig``) needs, from unique voxel
    coordinates: 4 levels, its conv1 kernel, its transformers' windows and hashing."""
    c = config
    return geometry_plan(
        coords,
        levels=4,
        conv1_kernel=c.conv1_kernel,
        windows=c.window_specs,
        scheme=c.scheme,
        bins=c.bins,
        rounds=c.rounds,
        seed=c.seed,
    )


@dataclass(frozen=True)
class Occupancy:
    """A batch's level-0 occupancy masks: ``bits`` (N, ceil(k^3/64)) int64 on the device."""

    bits: torch.Tensor
    kernel_size: int

    @property
    def volume(self) -> int:
        return self.kernel_size**3

    def dense(self, dtype: torch.dtype) -> torch.Tensor:
        """(N, k^3) 0/1 matrix (the torch path; bits past the last offset dropped)."""
        import torch

        if sys.byteorder != "little":  # words as they are: 64 shifts per word
            shifts = torch.arange(64, device=self.bits.device)
            words = (self.bits.unsqueeze(-1) >> shifts) & 1
            return words.reshape(len(self.bits), -1)[:, : self.volume].to(dtype)
        # Bytes of little-endian words: bit k is bit k % 8 of byte k // 8.
        by = self.bits.contiguous().view(torch.uint8)
        shifts = torch.arange(8, device=by.device, dtype=torch.uint8)
        unpacked = (by.unsqueeze(-1) >> shifts) & 1
        return unpacked.reshape(len(by), -1)[:, : self.volume].to(dtype)


@dataclass(frozen=True)
class BatchWindows:
    """Windows of several clouds at one level: ``index`` (W, size) into the level's batched
    voxels (-1 padded), ``cloud`` (W,) the cloud each window belongs to, ``ptr`` the first
    window of each cloud (len B+1)."""

    index: torch.Tensor
    cloud: torch.Tensor
    ptr: tuple[int, ...]

    @property
    def mask(self) -> torch.Tensor:
        return self.index >= 0


@dataclass(frozen=True)
class BatchPlan:
    """Several clouds' plans concatenated, as torch tensors on one device.

    ``ptr[l]`` (len B+1) gives each cloud's first voxel at level ``l``; ``coords[l]`` are
    float voxel coordinates (for positional encodings), ``batch[l]`` the cloud of each
    voxel."""

    coords: list[torch.Tensor]
    batch: list[torch.Tensor]
    ptr: list[tuple[int, ...]]
    occupancy: Occupancy
    conv1: KernelMap | None
    sub3: list[KernelMap]
    down: list[KernelMap]
    windows: dict[tuple[int, int], BatchWindows]

    @property
    def num_clouds(self) -> int:
        return len(self.ptr[0]) - 1

    def split(self, x: torch.Tensor, level: int = 0) -> list[torch.Tensor]:
        """Rows of a level's batched tensor per cloud."""
        p = self.ptr[level]
        return [x[p[b] : p[b + 1]] for b in range(self.num_clouds)]


def cat_maps(maps: Sequence[KernelMap], in_ptr: Sequence[int], out_ptr: Sequence[int]) -> KernelMap:
    """Several clouds' maps of one convolution as one map (numpy indices), each cloud's
    voxels offset by its start ``in_ptr`` / ``out_ptr``."""
    if len(maps) == 1:
        return maps[0]
    # Offset k holds every cloud's pairs of k in cloud order (so outputs stay sorted within
    # an offset, as per cloud): a parallel copy in Rust, no sort.
    cat_in, cat_out, ptr = _native.cat_kernel_maps(
        [np.asarray(m.input) for m in maps],
        [np.asarray(m.output) for m in maps],
        [np.asarray(m.ptr, np.int64) for m in maps],
        [int(v) for v in in_ptr[:-1]],
        [int(v) for v in out_ptr[:-1]],
    )
    return KernelMap(
        kernel_size=maps[0].kernel_size,
        input=cat_in,
        output=cat_out,
        ptr=tuple(ptr.tolist()),
        n_in=int(in_ptr[-1]),
        n_out=int(out_ptr[-1]),
        submanifold=maps[0].submanifold,
    )


def _cat_maps(
    maps: Sequence[KernelMap], in_ptr: Sequence[int], out_ptr: Sequence[int], device: torch.device
) -> KernelMap:
    return cat_maps(maps, in_ptr, out_ptr).to(device)


def _offsets(sizes: Sequence[int]) -> tuple[int, ...]:
    return tuple(int(v) for v in np.concatenate([[0], np.cumsum(sizes)]))


def collate_plans(
    plans: Sequence[GeometryPlan], device: torch.device | str | None = None
) -> BatchPlan:
    """Concatenates plans (the same levels and window specs) into one batch on ``device``."""
    import torch

    if not plans:
        raise ValueError("collate_plans needs at least one plan")
    dev = as_device(device)
    levels = plans[0].num_levels
    first = plans[0]
    if any(
        p.num_levels != levels
        or p.windows.keys() != first.windows.keys()
        or p.conv1_kernel != first.conv1_kernel
        for p in plans
    ):
        raise ValueError("plans to batch must have the same levels, conv1 kernel and windows")
    ptr = [_offsets([len(p.coords[lv]) for p in plans]) for lv in range(levels)]
    coords = [
        torch.from_numpy(np.concatenate([p.coords[lv] for p in plans])).to(dev, torch.float32)
        for lv in range(levels)
    ]
    batch = [
        torch.repeat_interleave(torch.arange(len(plans)), torch.tensor(np.diff(ptr[lv]))).to(dev)
        for lv in range(levels)
    ]
    sub3 = [_cat_maps([p.sub3[lv] for p in plans], ptr[lv], ptr[lv], dev) for lv in range(levels)]
    down = [
        _cat_maps([p.down[lv] for p in plans], ptr[lv], ptr[lv + 1], dev)
        for lv in range(levels - 1)
    ]
    windows = {}
    for key in plans[0].windows:
        level = key[0]
        idx = [
            np.where(p.windows[key] >= 0, p.windows[key] + ptr[level][b], -1)
            for b, p in enumerate(plans)
        ]
        counts = [len(i) for i in idx]
        windows[key] = BatchWindows(
            index=torch.from_numpy(np.concatenate(idx)).to(dev),
            cloud=torch.repeat_interleave(torch.arange(len(plans)), torch.tensor(counts)).to(dev),
            ptr=_offsets(counts),
        )
    return BatchPlan(
        coords=coords,
        batch=batch,
        ptr=ptr,
        occupancy=Occupancy(
            torch.from_numpy(np.concatenate([p.occupancy for p in plans])).to(dev),
            plans[0].conv1_kernel,
        ),
        conv1=None
        if any(p.conv1 is None for p in plans)
        else _cat_maps([p.conv1 for p in plans], ptr[0], ptr[0], dev),
        sub3=sub3,
        down=down,
        windows=windows,
    )
