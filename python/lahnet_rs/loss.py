"""FCGF's hardest-contrastive loss (``lib/trainer.py::HardestContrastiveLossTrainer``,
reference/protocols.md §4), per pair.

* positive term: ``relu(|f0 - f1|^2 - 0.1)`` over at most ``num_pos`` sampled positive pairs
  (the squared distance with a linear hinge, as FCGF's code);
* negative terms, both directions: for each sampled positive, the L2 distance to the
  nearest of ``num_neg`` random features of the *other* cloud, ``relu(1.4 - d_min)^2``,
  dropping candidates that are themselves a positive pair of that point (FCGF's hash mask);
* ``loss = pos + neg``, with ``neg`` the mean of the two directions.

Sampling uses the numpy generator passed in, so a training step is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class LossTerms:
    loss: torch.Tensor
    pos: torch.Tensor
    neg: torch.Tensor


def _pdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """FCGF's L2 ``pdist``: sqrt of the squared distance + 1e-7. Expanded as
    ``|a|^2 + |b|^2 - 2 a.b`` (one matmul): FCGF's broadcast form builds a (P, 256, C)
    tensor and was half of a CPU training step."""
    d = a.pow(2).sum(1, keepdim=True) + b.pow(2).sum(1) - 2.0 * (a @ b.T)
    return torch.sqrt(d.clamp_min(0.0) + 1e-7)


def _keys(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    return i.astype(np.int64) * n + j.astype(np.int64)


def hardest_contrastive(
    f0: torch.Tensor,
    f1: torch.Tensor,
    positives: np.ndarray,
    rng: np.random.Generator,
    *,
    num_pos: int = 1024,
    num_neg: int = 256,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
    safe_radius: float = 0.0,
    points: tuple[np.ndarray, np.ndarray] | None = None,
) -> LossTerms:
    """The loss of one pair: features ``f0`` (N0, C), ``f1`` (N1, C), ``positives`` (P, 2)
    index pairs into them.

    ``safe_radius`` > 0 (with ``points``: both clouds in one frame, source moved by the
    ground truth) also drops negative candidates closer than it to the anchor, as
    Predator's and GeoTransformer's losses do: at coarse voxels on small clouds 256 random
    candidates are dense, and FCGF's rule then demands that voxels just beyond the
    positive radius be pushed 1.4 apart, against the positive term (0 = FCGF exactly)."""
    positives = np.asarray(positives, dtype=np.int64).reshape(-1, 2)
    if len(positives) == 0:
        raise ValueError("a training pair has no positive correspondences (no overlap?)")
    n0, n1 = len(f0), len(f1)
    sel0 = rng.choice(n0, min(n0, num_neg), replace=False)
    sel1 = rng.choice(n1, min(n1, num_neg), replace=False)
    pos = positives
    if len(pos) > num_pos:
        pos = pos[rng.choice(len(pos), num_pos, replace=False)]
    dev = f0.device
    i0 = torch.from_numpy(pos[:, 0]).to(dev)
    i1 = torch.from_numpy(pos[:, 1]).to(dev)
    p0, p1 = f0[i0], f1[i1]
    d01 = _pdist(p0, f1[torch.from_numpy(sel1).to(dev)])
    d10 = _pdist(p1, f0[torch.from_numpy(sel0).to(dev)])
    if safe_radius > 0:
        if points is None:
            raise ValueError("safe_radius needs the points of both clouds")
        x0, x1 = points
        near01 = _near(x0[pos[:, 0]], x1[sel1], safe_radius)
        near10 = _near(x1[pos[:, 1]], x0[sel0], safe_radius)
        d01 = d01.masked_fill(torch.from_numpy(near01).to(dev), float("inf"))
        d10 = d10.masked_fill(torch.from_numpy(near10).to(dev), float("inf"))
    d01min, d01ind = d01.min(1)
    d10min, d10ind = d10.min(1)
    n = max(n0, n1)
    pos_keys = np.sort(_keys(positives[:, 0], positives[:, 1], n))  # sorted once, searched twice
    neg0 = _keys(pos[:, 0], sel1[d01ind.cpu().numpy()], n)
    neg1 = _keys(sel0[d10ind.cpu().numpy()], pos[:, 1], n)
    mask0 = torch.from_numpy(~_member(neg0, pos_keys)).to(dev) & torch.isfinite(d01min)
    mask1 = torch.from_numpy(~_member(neg1, pos_keys)).to(dev) & torch.isfinite(d10min)
    pos_loss = torch.relu((p0 - p1).pow(2).sum(1) - pos_margin).mean()
    neg_loss0 = torch.relu(neg_margin - d01min[mask0]).pow(2)
    neg_loss1 = torch.relu(neg_margin - d10min[mask1]).pow(2)
    neg_loss = (_mean(neg_loss0) + _mean(neg_loss1)) / 2
    return LossTerms(pos_loss + neg_loss, pos_loss, neg_loss)


def _member(q: np.ndarray, sorted_keys: np.ndarray) -> np.ndarray:
    """``np.isin(q, sorted_keys)`` by binary search (the keys are sorted once per pair)."""
    at = np.searchsorted(sorted_keys, q).clip(max=len(sorted_keys) - 1)
    return sorted_keys[at] == q


def _near(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """(len(a), len(b)) mask of pairs closer than ``radius``."""
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return d2 < radius * radius


def _mean(x: torch.Tensor) -> torch.Tensor:
    # Every candidate may be masked ("not every positive has a negative", D3Feat#7).
    return x.mean() if x.numel() else x.sum()
