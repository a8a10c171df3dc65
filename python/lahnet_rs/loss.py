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
    """FCGF's L2 ``pdist``: sqrt of the squared distance + 1e-7."""
    d = (a.unsqueeze(1) - b.unsqueeze(0)).pow(2).sum(-1)
    return torch.sqrt(d + 1e-7)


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
) -> LossTerms:
    """The loss of one pair: features ``f0`` (N0, C), ``f1`` (N1, C), ``positives`` (P, 2)
    index pairs into them."""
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
    d01min, d01ind = d01.min(1)
    d10min, d10ind = d10.min(1)
    n = max(n0, n1)
    pos_keys = _keys(positives[:, 0], positives[:, 1], n)
    neg0 = _keys(pos[:, 0], sel1[d01ind.cpu().numpy()], n)
    neg1 = _keys(sel0[d10ind.cpu().numpy()], pos[:, 1], n)
    mask0 = torch.from_numpy(~np.isin(neg0, pos_keys)).to(dev)
    mask1 = torch.from_numpy(~np.isin(neg1, pos_keys)).to(dev)
    pos_loss = torch.relu((p0 - p1).pow(2).sum(1) - pos_margin).mean()
    neg_loss0 = torch.relu(neg_margin - d01min[mask0]).pow(2)
    neg_loss1 = torch.relu(neg_margin - d10min[mask1]).pow(2)
    neg_loss = (_mean(neg_loss0) + _mean(neg_loss1)) / 2
    return LossTerms(pos_loss + neg_loss, pos_loss, neg_loss)


def _mean(x: torch.Tensor) -> torch.Tensor:
    # Every candidate may be masked ("not every positive has a negative", D3Feat#7).
    return x.mean() if x.numel() else x.sum()
