"""The hardest-contrastive loss against an explicit, slow reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lahnet_rs.loss import hardest_contrastive


def reference(f0, f1, positives, rng, num_pos, num_neg, safe=0.0, x0=None, x1=None):
    """Loops over sampled positives, written from FCGF's description; ``safe`` > 0 skips
    candidates within that distance of the anchor (points ``x0``, ``x1``)."""
    n0, n1 = len(f0), len(f1)
    sel0 = rng.choice(n0, min(n0, num_neg), replace=False)
    sel1 = rng.choice(n1, min(n1, num_neg), replace=False)
    pos = positives
    if len(pos) > num_pos:
        pos = pos[rng.choice(len(pos), num_pos, replace=False)]
    pos_set = {tuple(p) for p in positives.tolist()}
    pos_terms, neg0, neg1 = [], [], []
    for a, b in pos.tolist():
        d = float(((f0[a] - f1[b]) ** 2).sum())
        pos_terms.append(max(d - 0.1, 0.0))
        far = [k for k in sel1 if not safe or np.linalg.norm(x0[a] - x1[k]) >= safe]
        dists = [math.sqrt(float(((f0[a] - f1[k]) ** 2).sum()) + 1e-7) for k in far]
        if dists:
            k = int(np.argmin(dists))
            if (a, int(far[k])) not in pos_set:
                neg0.append(max(1.4 - dists[k], 0.0) ** 2)
        far = [k for k in sel0 if not safe or np.linalg.norm(x1[b] - x0[k]) >= safe]
        dists = [math.sqrt(float(((f1[b] - f0[k]) ** 2).sum()) + 1e-7) for k in far]
        if dists:
            k = int(np.argmin(dists))
            if (int(far[k]), b) not in pos_set:
                neg1.append(max(1.4 - dists[k], 0.0) ** 2)
    mean = lambda v: sum(v) / len(v) if v else 0.0  # noqa: E731
    p = mean(pos_terms)
    n = (mean(neg0) + mean(neg1)) / 2
    return p + n, p, n


@pytest.mark.parametrize("num_pos", [5, 1000])
def test_matches_reference(num_pos: int) -> None:
    g = np.random.default_rng(0)
    f0 = torch.nn.functional.normalize(torch.randn(40, 8, dtype=torch.float64), dim=1)
    f1 = torch.nn.functional.normalize(torch.randn(30, 8, dtype=torch.float64), dim=1)
    # Positives including near-duplicates, so that some hardest negatives are masked.
    positives = np.stack([g.integers(0, 40, 25), g.integers(0, 30, 25)], 1)
    f1[positives[:5, 1]] = f0[positives[:5, 0]] + 0.01
    got = hardest_contrastive(
        f0, f1, positives, np.random.default_rng(7), num_pos=num_pos, num_neg=12
    )
    want = reference(f0.numpy(), f1.numpy(), positives, np.random.default_rng(7), num_pos, 12)
    assert float(got.loss) == pytest.approx(want[0], rel=1e-9)
    assert float(got.pos) == pytest.approx(want[1], rel=1e-9)
    assert float(got.neg) == pytest.approx(want[2], rel=1e-9)


def test_safe_radius_matches_reference() -> None:
    g = np.random.default_rng(1)
    f0 = torch.nn.functional.normalize(torch.randn(40, 8, dtype=torch.float64), dim=1)
    f1 = torch.nn.functional.normalize(torch.randn(30, 8, dtype=torch.float64), dim=1)
    x0, x1 = g.uniform(0, 1, (40, 3)), g.uniform(0, 1, (30, 3))
    positives = np.stack([g.integers(0, 40, 25), g.integers(0, 30, 25)], 1)
    args = (f0, f1, positives)
    for safe in (0.3, 5.0):  # 5.0: every candidate is "near", no negative term at all
        got = hardest_contrastive(
            *args, np.random.default_rng(7), num_neg=12, safe_radius=safe, points=(x0, x1)
        )
        want = reference(
            f0.numpy(), f1.numpy(), positives, np.random.default_rng(7), 1024, 12, safe, x0, x1
        )
        assert float(got.loss) == pytest.approx(want[0], rel=1e-9)
        assert float(got.neg) == pytest.approx(want[2], rel=1e-9, abs=1e-12)
    plain = hardest_contrastive(*args, np.random.default_rng(7), num_neg=12)
    near = hardest_contrastive(
        *args, np.random.default_rng(7), num_neg=12, safe_radius=0.3, points=(x0, x1)
    )
    assert float(near.neg) != float(plain.neg)
    with pytest.raises(ValueError, match="points"):
        hardest_contrastive(*args, np.random.default_rng(7), safe_radius=0.3)


def test_gradients_and_perfect_features() -> None:
    f = torch.nn.functional.normalize(torch.randn(50, 16), dim=1)
    positives = np.stack([np.arange(50), np.arange(50)], 1)
    # Identical features for positives: no positive loss; far negatives: no negative loss.
    eye = torch.eye(50, 16).repeat(1, 1)
    t = hardest_contrastive(eye, eye.clone(), positives[:16], np.random.default_rng(0))
    assert float(t.pos) == 0.0 and float(t.neg) == 0.0
    x = f.clone().requires_grad_()
    y = f.flip(0).clone().requires_grad_()
    hardest_contrastive(x, y, positives, np.random.default_rng(0)).loss.backward()
    assert x.grad is not None and x.grad.abs().sum() > 0 and y.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="no positive"):
        hardest_contrastive(x, y, np.zeros((0, 2), np.int64), np.random.default_rng(0))


def test_membership_by_binary_search_equals_isin() -> None:
    from lahnet_rs.loss import _member

    rng = np.random.default_rng(0)
    keys = np.sort(rng.integers(0, 1000, 300))
    q = rng.integers(-5, 1010, 2000)
    np.testing.assert_array_equal(_member(q, keys), np.isin(q, keys))
