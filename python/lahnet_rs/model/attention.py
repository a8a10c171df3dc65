"""LAHNet's transformers on LSH windows (paper §4.3-4.4, eqs. 4-6).

Windows come from the geometry plan: ``index`` (W, M) into a level's voxels, -1 padded.
Padded slots are masked out of attention (as keys) and dropped from the output (as queries).
Every voxel sits in exactly one window, so outputs scatter back without collisions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .config import ATTENTION_LOGITS, PARTNER_RULES
from .plan import BatchPlan, BatchWindows

#: Scale of the positional encoding's input: offsets from the window centroid in voxels of
#: the level, divided by this (windows of 32-128 voxels span ~4-16 voxels).
PE_SCALE = 8.0


def gather_windows(x: torch.Tensor, windows: BatchWindows) -> torch.Tensor:
    """(N, C) -> (W, M, C), zeros in padded slots."""
    idx = windows.index.clamp(min=0)
    out = x[idx]
    return out * windows.mask.unsqueeze(-1).to(x.dtype)


def scatter_windows(x: torch.Tensor, out_win: torch.Tensor, windows: BatchWindows) -> torch.Tensor:
    """Writes the valid slots of (W, M, C) back to their voxels of ``x`` (N, C)."""
    mask = windows.mask
    return x.index_put((windows.index[mask],), out_win[mask])


def record_attention(
    record: list[float] | None,
    qh: torch.Tensor,
    k: torch.Tensor,
    key_mask: torch.Tensor,
    scale: float,
) -> None:
    """Appends the mean attention entropy / log(keys) of one attention call to ``record``
    (``qh`` (W, h, M, d), ``k`` (W, h, L, d), ``key_mask`` (W, L), logits ``scale qh kᵀ``)."""
    if record is None:
        return
    with torch.no_grad():
        logits = (qh.float() @ k.float().transpose(-1, -2)) * scale
        logits = logits.masked_fill(~key_mask[:, None, None, :], float("-inf"))
        prob = logits.softmax(-1)
        ent = -(prob * prob.clamp(min=1e-30).log()).sum(-1)  # (W, h, M)
        keys = key_mask.sum(-1).float()
        ok = keys > 1
        if bool(ok.any()):
            norm = ent[ok] / keys[ok].log()[:, None, None]
            record.append(float(norm.mean()))


#: Start and cap of the cosine logits' scale (Swin V2: 10 and 100).
COSINE_SCALE_INIT, COSINE_SCALE_MAX = 10.0, 100.0


class Attention(nn.Module):
    """Multi-head attention with an inner width ``heads * head_dim`` that may differ from the
    model width (the paper's IT: 4 heads x 128 on 256 channels); ``logits`` one of
    :data:`ATTENTION_LOGITS`."""

    def __init__(self, channels: int, heads: int, head_dim: int, logits: str = "dot") -> None:
        super().__init__()
        if logits not in ATTENTION_LOGITS:
            raise ValueError(f"attention logits must be one of {ATTENTION_LOGITS}, got {logits!r}")
        self.heads, self.head_dim, self.logits = heads, head_dim, logits
        #: When a list (set by ``diagnostics.Probe``), every call appends its attention
        #: entropy / log(keys).
        self.record: list[float] | None = None
        inner = heads * head_dim
        self.q = nn.Linear(channels, inner)
        self.kv = nn.Linear(channels, 2 * inner)
        self.out = nn.Linear(inner, channels)
        if logits == "cosine":
            init = torch.full((heads, 1, 1), math.log(COSINE_SCALE_INIT))
            self.log_scale = nn.Parameter(init)

    def forward(self, q: torch.Tensor, kv: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        """q (W, M, C), kv (W, L, C), key_mask (W, L) bool (True = attend) -> (W, M, C)."""
        w, m, _ = q.shape
        h, d = self.heads, self.head_dim
        qh = self.q(q).view(w, m, h, d).transpose(1, 2)
        k, v = self.kv(kv).view(w, kv.shape[1], 2, h, d).permute(2, 0, 3, 1, 4)
        scale = 1.0 / math.sqrt(d)
        if self.logits == "cosine":
            s = self.log_scale.clamp(max=math.log(COSINE_SCALE_MAX)).exp()
            qh, k, scale = F.normalize(qh, dim=-1) * s, F.normalize(k, dim=-1), 1.0
        record_attention(self.record, qh, k, key_mask, scale)
        mask = key_mask[:, None, None, :]
        o = F.scaled_dot_product_attention(qh, k, v, attn_mask=mask, scale=scale)
        return self.out(o.transpose(1, 2).reshape(w, m, h * d))


class FeedForward(nn.Sequential):
    def __init__(self, channels: int, ratio: int) -> None:
        super().__init__(
            nn.Linear(channels, ratio * channels), nn.GELU(), nn.Linear(ratio * channels, channels)
        )


Seeds = int | Sequence[int] | None


def cross_windows(windows: BatchWindows, cwn: int, seed: Seeds) -> torch.Tensor:
    """For every window, ``cwn`` distinct other windows of the same cloud, uniformly at
    random (-1 where the cloud has fewer): (W, cwn) int64 on the CPU.

    With a ``seed`` (one for all clouds, or one per cloud), each cloud's choice comes from a
    generator seeded with it, so it does not depend on the cloud's place in the batch or on
    which process holds it. Without, from torch's global generator."""
    out = torch.full((windows.index.shape[0], cwn), -1, dtype=torch.long)
    p = windows.ptr
    for b in range(len(p) - 1):
        n = p[b + 1] - p[b]
        take = min(cwn, n - 1)
        if take <= 0:
            continue
        s = seed if seed is None or isinstance(seed, int) else seed[b]
        gen = torch.Generator().manual_seed(s) if s is not None else None
        scores = torch.rand(n, n, generator=gen)
        scores.fill_diagonal_(-1.0)  # never the window itself
        out[p[b] : p[b + 1], :take] = scores.topk(take, dim=1).indices + p[b]
    return out


class GroupTransformer(nn.Module):
    """Pre-LN windowed self-attention + FFN (eq. 4); queries from a window, keys and values
    from the window and ``cwn`` other windows of the same cloud (cross-window interaction).

    Positional encoding: an MLP of each voxel's offset from its own window's centroid,
    added to the normalised features before attention. It is translation invariant, costs
    one small MLP per voxel (shared by every window that reads the voxel as a key), and keeps
    a borrowed window's keys in their own local frame: offsets to a random far window would
    be large and arbitrary.
    """

    def __init__(
        self,
        channels: int,
        heads: int,
        head_dim: int,
        *,
        level: int,
        window: int,
        cwn: int = 2,
        ffn_ratio: int = 2,
        positional_encoding: bool = True,
        logits: str = "dot",
    ) -> None:
        super().__init__()
        self.level, self.window, self.cwn = level, window, cwn
        self.norm1 = nn.LayerNorm(channels)
        self.attn = Attention(channels, heads, head_dim, logits)
        self.norm2 = nn.LayerNorm(channels)
        self.ffn = FeedForward(channels, ffn_ratio)
        self.pe = (
            nn.Sequential(nn.Linear(3, channels), nn.GELU(), nn.Linear(channels, channels))
            if positional_encoding
            else None
        )

    @property
    def key(self) -> tuple[int, int]:
        return (self.level, self.window)

    def positions(self, plan: BatchPlan, windows: BatchWindows) -> torch.Tensor:
        """(W, M, 3) offsets of each slot from its window's centroid, scaled."""
        pts = gather_windows(plan.coords[self.level], windows)
        mask = windows.mask.unsqueeze(-1).to(pts.dtype)
        centroid = (pts * mask).sum(1, keepdim=True) / mask.sum(1, keepdim=True)
        return (pts - centroid) * mask / PE_SCALE

    def forward(self, x: torch.Tensor, plan: BatchPlan, seed: Seeds) -> torch.Tensor:
        windows = plan.windows[self.key]
        xw = gather_windows(x, windows)  # (W, M, C)
        t = self.norm1(xw)
        if self.pe is not None:
            t = t + self.pe(self.positions(plan, windows).to(t.dtype))
        others = cross_windows(windows, self.cwn, seed).to(x.device)
        own = torch.arange(t.shape[0], device=x.device).unsqueeze(1)
        kv_win = torch.cat([own, others.clamp(min=0)], dim=1)  # (W, 1 + cwn)
        w, _, c = t.shape
        kv = t[kv_win].reshape(w, -1, c)
        valid = torch.cat([torch.ones_like(own, dtype=torch.bool), others >= 0], dim=1)
        key_mask = (windows.mask[kv_win] & valid.unsqueeze(-1)).reshape(w, -1)
        o = xw + self.attn(t, kv, key_mask)
        o = o + self.ffn(self.norm2(o))
        return scatter_windows(x, o, windows)


#: The dual softmax's temperature (config.PARTNER_RULES).
DUAL_SOFTMAX_TEMPERATURE = 0.1


def partner_scores(gp: torch.Tensor, gq: torch.Tensor, rule: str) -> torch.Tensor:
    """(W_p, W_q) scores whose row / column argmax pick the partners."""
    if rule == "argmax":
        return gp @ gq.T  # the paper's W
    c = F.normalize(gp, dim=1) @ F.normalize(gq, dim=1).T
    if rule == "cosine":
        return c
    if rule == "dual_softmax":
        z = c / DUAL_SOFTMAX_TEMPERATURE
        return z.softmax(dim=1) * z.softmax(dim=0)
    raise ValueError(f"partner rule must be one of {PARTNER_RULES}, got {rule!r}")


class InteractionTransformer(nn.Module):
    """Bidirectional cross-attention between matched windows of a pair (eqs. 5-6).

    Each cloud's windows are max-pooled to vectors ``G``; the overlap matrix ``W = G_p G_q^T``
    matches every window of one cloud to its best window of the other (argmax along the
    row, resp. column), and each window's voxels attend (pre-LN) to its partner's, then an
    FFN. Both directions read the features before the block, with shared weights (the
    network is siamese), so the result does not depend on which cloud is the source. No
    positional encoding: the two clouds' coordinates are in unrelated frames.
    """

    def __init__(
        self,
        channels: int,
        heads: int = 4,
        head_dim: int = 128,
        *,
        level: int,
        window: int = 32,
        ffn_ratio: int = 2,
        partner: str = "argmax",
        logits: str = "dot",
    ) -> None:
        super().__init__()
        if partner not in PARTNER_RULES:
            raise ValueError(f"partner must be one of {PARTNER_RULES}, got {partner!r}")
        self.level, self.window, self.partner = level, window, partner
        self.norm1 = nn.LayerNorm(channels)
        self.attn = Attention(channels, heads, head_dim, logits)
        self.norm2 = nn.LayerNorm(channels)
        self.ffn = FeedForward(channels, ffn_ratio)

    @property
    def key(self) -> tuple[int, int]:
        return (self.level, self.window)

    @staticmethod
    def partners(
        g: torch.Tensor,
        windows: BatchWindows,
        pairs: Sequence[tuple[int, int]],
        rule: str = "argmax",
    ) -> torch.Tensor:
        """Global index of each window's best partner in the paired cloud (-1 if unpaired),
        by ``rule`` (:data:`PARTNER_RULES`)."""
        out = torch.full((g.shape[0],), -1, dtype=torch.long, device=g.device)
        p = windows.ptr
        for a, b in pairs:
            score = partner_scores(g[p[a] : p[a + 1]], g[p[b] : p[b + 1]], rule)
            out[p[a] : p[a + 1]] = score.argmax(dim=1) + p[b]
            out[p[b] : p[b + 1]] = score.argmax(dim=0) + p[a]
        return out

    def forward(
        self, x: torch.Tensor, plan: BatchPlan, pairs: Sequence[tuple[int, int]]
    ) -> torch.Tensor:
        windows = plan.windows[self.key]
        xw = gather_windows(x, windows)
        mask = windows.mask
        g = xw.masked_fill(~mask.unsqueeze(-1), float("-inf")).amax(dim=1)  # (W, C)
        partner = self.partners(g, windows, pairs, self.partner)
        has = partner >= 0
        if not bool(has.any()):
            return x
        q_idx = has.nonzero().squeeze(1)
        k_idx = partner[q_idx]
        t = self.norm1(xw[q_idx])
        kv = self.norm1(xw[k_idx])
        o = xw[q_idx] + self.attn(t, kv, mask[k_idx])
        o = o + self.ffn(self.norm2(o))
        out_win = xw.index_copy(0, q_idx, o)
        return scatter_windows(x, out_win, windows)
