"""The convolution-only network (the FCGF configuration, both transformers off) on the CPU
without torch: numpy arrays through the Rust sparse convolution, batch norm folded in.

``register`` and ``extract_features`` describe clouds with it whenever the model has no
transformer and runs on the CPU, so a process that only registers never imports torch
(about 2.5 s and 600 MB here) and every CPU entry point computes the same features. The
torch network (:class:`.lahnet.LAHNet`) stays the reference, the trainer's and the GPU's;
tests hold the two equal to float rounding.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .. import _native
from .config import LAHNetConfig, read_config
from .plan import GeometryPlan, KernelMap, cat_maps, plan_for

if TYPE_CHECKING:
    from .lahnet import LAHNet

F32 = npt.NDArray[np.float32]
#: torch's BatchNorm1d default, which the network's batch norms use.
BN_EPS = 1e-5


@dataclass(frozen=True)
class _Conv:
    """A convolution with its batch norm folded in: ``weight`` (K, C_in, C_out), ``bias``."""

    weight: F32
    bias: F32
    transpose: bool = False


@dataclass(frozen=True)
class _Stage:
    """conv -> (folded BN) -> residual block of two 3x3x3 convs, as :class:`.backbone.Stage`."""

    conv: _Conv
    block: tuple[_Conv, _Conv]


class ConvNet:
    """A saved convolution-only LAHNet for CPU inference: :meth:`load` reads the files
    ``LAHNet.save`` writes (no torch), :meth:`from_model` copies a torch model's weights."""

    #: Duck-typed with :class:`.lahnet.LAHNet` where the pipeline asks.
    it = None
    gt = ()

    def __init__(self, config: LAHNetConfig, tensors: Mapping[str, Any]) -> None:
        if config.group_transformer or config.interaction_transformer:
            raise ValueError("ConvNet runs the convolution-only configuration (no transformers)")
        self.config = config
        get = _Tensors(tensors, _shapes(config))
        self._enc = [_stage(get, f"backbone.enc.{i}") for i in range(4)]
        # The network's input is all ones: conv1 sums its weights over the occupied offsets
        # (the torch path's occupancy_conv), so only the sums over input channels are used.
        self._conv1_sums = np.ascontiguousarray(self._enc[0].conv.weight.sum(1))
        self._dec = [_stage(get, f"backbone.dec.{i}", transpose=True) for i in range(3)]
        # The 1x1 layers as one-offset convolutions: each row's sum then runs in the same
        # order whatever the batch (numpy's GEMM rounds a row by where it falls in a tile).
        self._head = np.ascontiguousarray(get("backbone.head.weight").T[None])
        self._final = np.ascontiguousarray(get("backbone.final.weight").T[None])
        self._final_bias = get("backbone.final.bias")
        get.check_all_used()

    @classmethod
    def load(cls, path: str | Path) -> ConvNet:
        """The model saved at ``path`` (``.safetensors`` + ``.json``), read as numpy."""
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        config, w_path = read_config(path)
        try:
            tensors = load_file(str(w_path))
        except (SafetensorError, OSError) as e:
            raise ValueError(f"cannot read weights {w_path}: {e}") from None
        try:
            return cls(config, tensors)
        except ValueError as e:
            raise ValueError(f"{w_path}: {e}") from None

    @classmethod
    def from_model(cls, model: LAHNet) -> ConvNet:
        """The torch model's current weights and batch-norm statistics."""
        state = model.state_dict()
        return cls(model.config, {k: v.detach().cpu().numpy() for k, v in state.items()})

    @staticmethod
    def supports(config: LAHNetConfig) -> bool:
        return not (config.group_transformer or config.interaction_transformer)

    def to(self, device: Any) -> ConvNet:
        """Itself on the CPU; any other device needs the torch model (``lr.load_model``)."""
        kind = device if isinstance(device, str) else getattr(device, "type", device)
        if device is not None and kind != "cpu":
            raise ValueError(
                f"ConvNet runs on the CPU, not {device!r}: load the torch model with "
                "lahnet_rs.load_model(path, device=...)"
            )
        return self

    def plan(self, coords: Any) -> GeometryPlan:
        """The geometry plan this configuration needs (as ``LAHNet.plan``)."""
        return plan_for(self.config, coords)

    def describe(self, plans: Sequence[GeometryPlan]) -> list[F32]:
        """(N_0, out) float32 features of every cloud, the clouds run as one batch."""
        if not plans:
            raise ValueError("describe needs at least one plan")
        batch = _Batch(plans)
        x: F32 | None = None
        skips: list[F32] = []
        for level, stage in enumerate(self._enc):
            if x is None:
                s = _native.occupancy_conv(batch.occupancy, self._conv1_sums)
                s += stage.conv.bias
                s = _block(stage.block, s, batch.sub3[0])
            else:
                s = _run_stage(stage, x, batch.down[level - 1], batch.sub3[level])
            skips.append(s)
            x = np.maximum(s, 0)
        assert x is not None
        for i, stage in enumerate(self._dec):
            level = 2 - i
            if i > 0:
                x = np.concatenate([x, skips[level + 1]], axis=1)
            x = np.maximum(_run_stage(stage, x, batch.down[level], batch.sub3[level]), 0)
        x = np.concatenate([x, skips[0]], axis=1)
        x = np.maximum(_native.conv_apply(x, self._head, batch.rows), 0)
        x = _native.conv_apply(x, self._final, batch.rows) + self._final_bias
        if self.config.normalize:
            x = x / np.maximum(np.sqrt(np.einsum("ij,ij->i", x, x)), 1e-12)[:, None]
        x = np.ascontiguousarray(x, dtype=np.float32)
        return [x[a:b] for a, b in zip(batch.ptr[:-1], batch.ptr[1:], strict=True)]


class _Batch:
    """Several clouds' plans concatenated (numpy) with every map in its Rust form."""

    def __init__(self, plans: Sequence[GeometryPlan]) -> None:
        levels = plans[0].num_levels
        ptr = [_offsets([len(p.coords[lv]) for p in plans]) for lv in range(levels)]
        self.ptr = ptr[0]
        rows = np.arange(self.ptr[-1], dtype=np.int64)
        self.rows = _native.conv_map(
            rows, rows, np.array([0, len(rows)], np.int64), *[len(rows)] * 2
        )
        self.occupancy = np.concatenate([p.occupancy for p in plans]).view(np.uint64)
        self.sub3 = [
            _rust(cat_maps([p.sub3[lv] for p in plans], ptr[lv], ptr[lv])) for lv in range(levels)
        ]
        self.down = [
            _rust(cat_maps([p.down[lv] for p in plans], ptr[lv], ptr[lv + 1]))
            for lv in range(levels - 1)
        ]


def _offsets(sizes: Sequence[int]) -> list[int]:
    return [0, *np.cumsum(sizes).tolist()]


def _rust(kmap: KernelMap) -> Any:
    return _native.conv_map(
        np.asarray(kmap.input, np.int64),
        np.asarray(kmap.output, np.int64),
        np.asarray(kmap.ptr, np.int64),
        kmap.n_in,
        kmap.n_out,
    )


def _apply(conv: _Conv, x: F32, cmap: Any) -> F32:
    out = _native.conv_apply(x, conv.weight, cmap, by_input=conv.transpose)
    out += conv.bias
    return out


def _block(block: tuple[_Conv, _Conv], x: F32, sub3: Any) -> F32:
    out = np.maximum(_apply(block[0], x, sub3), 0)
    out = _apply(block[1], out, sub3)
    out += x
    return np.maximum(out, 0, out=out)


def _run_stage(stage: _Stage, x: F32, cmap: Any, sub3: Any) -> F32:
    return _block(stage.block, _apply(stage.conv, np.ascontiguousarray(x), cmap), sub3)


class _Tensors:
    """Looks up weights by name, checks their shapes, and remembers which were used."""

    def __init__(self, tensors: Mapping[str, Any], shapes: dict[str, tuple[int, ...]]) -> None:
        self.tensors, self.shapes, self.used = tensors, shapes, set()

    def __call__(self, name: str) -> F32:
        if name not in self.tensors:
            raise ValueError(f"the weights lack {name}")
        a = np.asarray(self.tensors[name])
        if a.shape != self.shapes[name]:
            raise ValueError(f"{name} has shape {a.shape}, the config says {self.shapes[name]}")
        if a.dtype != np.float32:
            raise ValueError(f"{name} is {a.dtype}, not float32")
        self.used.add(name)
        return a

    def check_all_used(self) -> None:
        extra = sorted(
            k for k in self.tensors if k not in self.used and not k.endswith("num_batches_tracked")
        )
        if extra:
            raise ValueError(f"the weights hold tensors the config has no place for: {extra[:5]}")


def _shapes(c: LAHNetConfig) -> dict[str, tuple[int, ...]]:
    """Every tensor of the convolution-only network's state dict and its shape."""
    ch, tr = c.channels, c.tr_channels
    stages = [("backbone.enc.0", c.in_channels, ch[0], c.conv1_kernel)]
    stages += [(f"backbone.enc.{i}", ch[i - 1], ch[i], 3) for i in range(1, 4)]
    stages += [
        ("backbone.dec.0", ch[3], tr[3], 3),
        ("backbone.dec.1", tr[3] + ch[2], tr[2], 3),
        ("backbone.dec.2", tr[2] + ch[1], tr[1], 3),
    ]
    shapes: dict[str, tuple[int, ...]] = {}

    def conv_bn(conv: str, bn: str, cin: int, cout: int, k: int) -> None:
        shapes[f"{conv}.weight"] = (k**3, cin, cout)
        for s in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{bn}.{s}"] = (cout,)

    for name, cin, cout, k in stages:
        conv_bn(f"{name}.conv", f"{name}.norm", cin, cout, k)
        conv_bn(f"{name}.block.conv1", f"{name}.block.norm1", cout, cout, 3)
        conv_bn(f"{name}.block.conv2", f"{name}.block.norm2", cout, cout, 3)
    shapes["backbone.head.weight"] = (tr[0], tr[1] + ch[0])
    shapes["backbone.final.weight"] = (c.out_channels, tr[0])
    shapes["backbone.final.bias"] = (c.out_channels,)
    return shapes


def _folded(get: _Tensors, conv: str, bn: str, transpose: bool = False) -> _Conv:
    # The eval-mode batch norm y = s x + t, s = gamma / sqrt(var + eps), t = beta - mean s,
    # moved into the convolution before it (the operations of fold.py's _fold, in float32).
    var, mean = get(f"{bn}.running_var"), get(f"{bn}.running_mean")
    scale = (np.float32(1) / np.sqrt(var + np.float32(BN_EPS))) * get(f"{bn}.weight")
    shift = -mean * scale + get(f"{bn}.bias")
    weight = np.ascontiguousarray(get(f"{conv}.weight") * scale, dtype=np.float32)
    return _Conv(weight, shift.astype(np.float32), transpose)


def _stage(get: _Tensors, name: str, transpose: bool = False) -> _Stage:
    conv = _folded(get, f"{name}.conv", f"{name}.norm", transpose)
    block = (
        _folded(get, f"{name}.block.conv1", f"{name}.block.norm1"),
        _folded(get, f"{name}.block.conv2", f"{name}.block.norm2"),
    )
    return _Stage(conv, block)
