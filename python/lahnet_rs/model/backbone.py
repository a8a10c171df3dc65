"""FCGF's ResUNetBN2C on sparse convolutions (reference/protocols.md §4), with hooks where
LAHNet's transformers run (after the level-1 and level-3 encoder stages)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .plan import BatchPlan, KernelMap, Occupancy
from .sparse import SparseConv, batch_norm

#: ``hook(level, features) -> features``, applied to an encoder stage's output.
Hook = Callable[[int, torch.Tensor], torch.Tensor]


class BasicBlock(nn.Module):
    """Two 3x3x3 convs with BN and a residual add (FCGF's BasicBlockBN)."""

    def __init__(self, channels: int, bn_momentum: float) -> None:
        super().__init__()
        self.conv1 = SparseConv(channels, channels, 3)
        self.norm1 = batch_norm(channels, bn_momentum)
        self.conv2 = SparseConv(channels, channels, 3)
        self.norm2 = batch_norm(channels, bn_momentum)

    def forward(self, x: torch.Tensor, kmap: KernelMap) -> torch.Tensor:
        out = F.relu(self.norm1(self.conv1(x, kmap)))
        out = self.norm2(self.conv2(out, kmap))
        return F.relu(out + x)


class Stage(nn.Module):
    """conv (stride 1, 2 or transposed 2) -> BN -> block, FCGF's unit."""

    def __init__(
        self, cin: int, cout: int, kernel: int, bn_momentum: float, *, transpose: bool = False
    ) -> None:
        super().__init__()
        self.conv = SparseConv(cin, cout, kernel, transpose=transpose)
        self.norm = batch_norm(cout, bn_momentum)
        self.block = BasicBlock(cout, bn_momentum)

    def forward(self, x: torch.Tensor, kmap: KernelMap, sub3: KernelMap) -> torch.Tensor:
        return self.block(self.norm(self.conv(x, kmap)), sub3)

    def forward_ones(self, occ: Occupancy, sub3: KernelMap) -> torch.Tensor:
        """The stage on an all-ones input (the network's first), from the occupancy mask."""
        return self.block(self.norm(self.conv.forward_ones(occ)), sub3)


class ResUNet(nn.Module):
    """Encoder ``channels`` (strides 1, 2, 4, 8), decoder ``tr_channels`` with skip
    concatenation, 1x1 convs to ``out_channels``, optional L2 normalisation."""

    def __init__(
        self,
        *,
        in_channels: int = 1,
        out_channels: int = 32,
        channels: Sequence[int] = (32, 64, 128, 256),
        tr_channels: Sequence[int] = (64, 64, 64, 128),
        conv1_kernel: int = 7,
        bn_momentum: float = 0.05,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        if len(channels) != 4 or len(tr_channels) != 4:
            raise ValueError("channels and tr_channels must have 4 entries (4 levels)")
        c, t = list(channels), list(tr_channels)
        m = bn_momentum
        self.normalize = normalize
        self.enc = nn.ModuleList(
            [Stage(in_channels, c[0], conv1_kernel, m)]
            + [Stage(c[i - 1], c[i], 3, m) for i in range(1, 4)]
        )
        # Decoder level l (3 -> 0): input is the level-(l+1) decoder output, concatenated
        # with the encoder's skip at l+1 except at the bottleneck.
        self.dec = nn.ModuleList(
            [
                Stage(c[3], t[3], 3, m, transpose=True),  # 8 -> 4
                Stage(t[3] + c[2], t[2], 3, m, transpose=True),  # 4 -> 2
                Stage(t[2] + c[1], t[1], 3, m, transpose=True),  # 2 -> 1
            ]
        )
        self.head = nn.Linear(t[1] + c[0], t[0], bias=False)  # FCGF's 1x1 conv1_tr
        self.final = nn.Linear(t[0], out_channels)

    def forward(self, plan: BatchPlan, hook: Hook | None = None) -> torch.Tensor:
        # FCGF's input features are ones: the first stage needs only the occupancy mask.
        x: torch.Tensor | None = None
        skips: list[torch.Tensor] = []
        for level, stage in enumerate(self.enc):
            if x is None:
                s = stage.forward_ones(plan.occupancy, plan.sub3[0])
            else:
                s = stage(x, plan.down[level - 1], plan.sub3[level])
            if hook is not None:
                s = hook(level, s)
            skips.append(s)
            x = F.relu(s)
        for i, stage in enumerate(self.dec):
            level = 2 - i  # output level
            if i > 0:
                x = torch.cat([x, skips[level + 1]], dim=1)
            x = F.relu(stage(x, plan.down[level], plan.sub3[level]))
        x = F.relu(self.head(torch.cat([x, skips[0]], dim=1)))
        x = self.final(x)
        return F.normalize(x, dim=1) if self.normalize else x
