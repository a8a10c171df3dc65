"""RANSAC (and sc2) on real 3DMatch pairs with ground-truth correspondences drowned in outliers."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs.metrics import rre, rte

CASES = [("ransac", share) for share in (0.90, 0.95, 0.97)]
CASES += [("sc2", share) for share in (0.90, 0.95, 0.99)]


@pytest.mark.parametrize(("estimator", "outlier_share"), CASES)
@pytest.mark.parametrize("pair", [0, 1, 2])
def test_recovers_real_pairs_through_outliers(contaminated, pair, estimator, outlier_share):
    """Both estimators (sc2 up to 99 % outliers, tests/test_sc2.py has the rest of it)."""
    for seed in (0, 1):
        src, tgt, corr, gt = contaminated(pair, outlier_share, seed)
        if estimator == "sc2":
            res = lr.sc2(src, tgt, corr, distance=0.05)
        else:
            # 3 % inliers need ~255k draws for 99.9 % confidence: raise the cap accordingly.
            res = lr.ransac(src, tgt, corr, distance=0.05, max_iterations=1_000_000, seed=seed)
        assert res.success
        assert rre(res.transform, gt) < 1.0 and rte(res.transform, gt) < 0.03, (
            pair,
            outlier_share,
            seed,
            rre(res.transform, gt),
            rte(res.transform, gt),
        )
        truth = lr.metrics.inlier_ratio(src, tgt, corr, gt, tau1=0.05)
        assert res.fitness == pytest.approx(truth, abs=0.01)


def test_same_result_on_any_thread_count(contaminated):
    src, tgt, corr, _ = contaminated(1, 0.9, 3)
    with lr.num_threads(1):
        one = lr.ransac(src, tgt, corr, seed=7)
    with lr.num_threads(2):
        two = lr.ransac(src, tgt, corr, seed=7)
    np.testing.assert_array_equal(one.transform, two.transform)
    np.testing.assert_array_equal(one.inliers, two.inliers)
    assert one.iterations == two.iterations


def test_synthetic_exact_recovery_and_stats(rng):
    src = rng.uniform(-1, 1, size=(400, 3)).astype(np.float32)
    c, s = np.cos(0.8), np.sin(0.8)
    gt = np.array([[c, -s, 0, 0.2], [s, c, 0, -0.1], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    tgt = (src @ gt[:3, :3].T + gt[:3, 3]).astype(np.float32)
    corr = np.stack([np.arange(400), np.arange(400)], axis=1)
    res = lr.ransac(src, tgt, corr, distance=0.01)
    np.testing.assert_allclose(res.transform, gt, atol=1e-5)
    assert res.fitness == 1.0 and res.inliers.all() and res.inlier_rmse < 1e-5
    assert res.iterations <= 256  # all inliers: stops after the first batch


def test_degenerate_and_bad_input():
    line = np.stack([np.linspace(0, 1, 30)] * 3, axis=1).astype(np.float32)
    corr = np.stack([np.arange(30), np.arange(30)], axis=1)
    res = lr.ransac(line, line, corr, max_iterations=2000)
    assert not res.success and not res.inliers.any()
    np.testing.assert_array_equal(res.transform, np.eye(4))
    with pytest.raises(ValueError, match="at least 3"):
        lr.ransac(line, line, corr[:2])
    with pytest.raises(ValueError, match="out of range"):
        lr.ransac(line, line, corr + 5)
    with pytest.raises(ValueError, match="non-negative"):
        lr.ransac(line, line, corr - 1)
    with pytest.raises(TypeError, match="integer"):
        lr.ransac(line, line, corr.astype(float))
    with pytest.raises(ValueError, match="distance"):
        lr.ransac(line, line, corr, distance=0)
    with pytest.raises(ValueError, match="confidence"):
        lr.ransac(line, line, corr, confidence=1.0)
    bad = line.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        lr.ransac(bad, line, corr)
