"""The spatial-compatibility estimator (sc2) against its numpy reference and on bad input
(real pairs drowned in outliers: tests/test_ransac.py, beside RANSAC)."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs import reference
from lahnet_rs.metrics import rre


def _scene(rng: np.random.Generator, k: int, outliers: float):
    src = rng.uniform(0, 2, (k, 3)).astype(np.float32)
    a = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(a), np.sin(a)
    gt = np.array([[c, -s, 0, 0.3], [s, c, 0, -0.2], [0, 0, 1, 0.1], [0, 0, 0, 1.0]])
    tgt = (src @ gt[:3, :3].T + gt[:3, 3] + rng.normal(0, 0.01, (k, 3))).astype(np.float32)
    bad = rng.random(k) < outliers
    tgt[bad] = rng.uniform(0, 2, (int(bad.sum()), 3))
    return src, tgt, np.stack([np.arange(k)] * 2, 1), gt


def _refit(src, tgt, corr, h, distance, rounds, weighted):
    """The refinement of ransac.rs::finish with the reference Kabsch: plain (rounds + 1
    unweighted refits) or SC²-PCR's (weights 1 / (1 + (r / d)^2), until the count settles)."""
    p = src[corr[:, 0]].astype(np.float64)
    q = tgt[corr[:, 1]].astype(np.float64)

    def res(t):
        return np.linalg.norm(p @ t[:3, :3].T + t[:3, 3] - q, axis=1)

    keep = res(h) < distance
    for _ in range(rounds if weighted else rounds + 1):
        w = 1.0 / (1.0 + (res(h)[keep] / distance) ** 2) if weighted else np.ones(keep.sum())
        t = reference.weighted_kabsch(p[keep], q[keep], w)
        if t is None or (res(t) < distance).sum() < 3:
            break
        settled = weighted and (res(t) < distance).sum() == keep.sum()
        h, keep = t, res(t) < distance
        if settled:
            break
    return h, keep


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("outliers", [0.5, 0.8])
@pytest.mark.parametrize("weighted", [False, True])
def test_equals_the_numpy_reference(seed, outliers, weighted):
    rng = np.random.default_rng(seed)
    src, tgt, corr, _ = _scene(rng, 240, outliers)
    kw = dict(distance=0.08, compat_distance=0.06, nms_radius=0.15, k1=12, k2=8)
    rounds = 6 if weighted else 2
    got = lr.sc2(src, tgt, corr, **kw, refine_rounds=rounds, weighted_refit=weighted)
    want = reference.sc2(src, tgt, corr, **kw)
    assert list(got.seeds) == want["seeds"]
    assert got.consensus == want["consensus"]
    assert got.best == want["best"]
    assert got.iterations == len(want["seeds"])
    h, keep = _refit(src, tgt, corr, want["hypotheses"][want["best"]], 0.08, rounds, weighted)
    np.testing.assert_allclose(got.transform, h, atol=1e-6)
    np.testing.assert_array_equal(got.inliers, keep)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_confident_sample_equals_the_reference_on_it_refitted_on_all(seed):
    """``sample=m``: the reference run on the correspondences ``floor(i K / m)``, its winner
    refitted on all K; when the winner has fewer than ``sample_inliers`` inliers among the
    sample, exactly the full run."""
    rng = np.random.default_rng(seed)
    src, tgt, corr, gt = _scene(rng, 600, 0.5)
    kw = dict(distance=0.08, compat_distance=0.06, nms_radius=0.15, k1=12, k2=8)
    pick = np.arange(150) * 600 // 150
    want = reference.sc2(src, tgt, corr[pick], **kw)
    count = want["counts"][want["best"]]
    assert 50 <= count <= 100  # about half of the 150 are inliers
    got = lr.sc2(src, tgt, corr, **kw, refine_rounds=6, sample=150, sample_inliers=count)
    assert got.sampled
    assert list(got.seeds) == [int(pick[i]) for i in want["seeds"]]
    assert got.consensus == [[int(pick[i]) for i in c] for c in want["consensus"]]
    assert got.best == want["best"] and got.iterations == len(want["seeds"])
    h, keep = _refit(src, tgt, corr, want["hypotheses"][want["best"]], 0.08, 6, True)
    np.testing.assert_allclose(got.transform, h, atol=1e-6)
    np.testing.assert_array_equal(got.inliers, keep)  # all 600, not the sample's
    assert rre(got.transform, gt) < 2
    unsure = lr.sc2(src, tgt, corr, **kw, sample=150, sample_inliers=count + 1)
    exact = lr.sc2(src, tgt, corr, **kw)
    assert not unsure.sampled and not exact.sampled
    np.testing.assert_array_equal(unsure.transform, exact.transform)
    assert list(unsure.seeds) == list(exact.seeds) and unsure.consensus == exact.consensus
    small = lr.sc2(src, tgt, corr, **kw, sample=301, sample_inliers=0)  # K < 2 * sample
    assert not small.sampled and list(small.seeds) == list(exact.seeds)
    for bad in (-1, 40_001):
        with pytest.raises(ValueError, match="sample"):
            lr.sc2(src, tgt, corr, sample=bad)
    with pytest.raises(TypeError, match="sample_inliers"):
        lr.sc2(src, tgt, corr, sample=100, sample_inliers=1.5)


def _near(a: np.ndarray, b: np.ndarray, shift: float) -> bool:
    return rre(a, b) < 5.0 and np.linalg.norm(a[:3, 3] - b[:3, 3]) < shift


def _three_motions(rng: np.random.Generator):
    """Correspondences of three rigid motions, each in a region of its own (so a seed lies
    in each), and noise."""
    groups = []
    for g, (angle, shift, n) in enumerate([(0.3, 0.3, 200), (1.5, -0.5, 120), (-2.0, 0.8, 80)]):
        c, s = np.cos(angle), np.sin(angle)
        t = np.array([[c, -s, 0, shift], [s, c, 0, -shift], [0, 0, 1, 0.1], [0, 0, 0, 1.0]])
        p = rng.uniform(0, 1, (n, 3)) + np.array([3.0 * g, 0.0, 0.0])
        groups.append((p, p @ t[:3, :3].T + t[:3, 3]))
    noise = rng.uniform(0, 1, (100, 3))
    groups.append((noise, rng.uniform(0, 1, (100, 3))))
    src = np.concatenate([a for a, _ in groups]).astype(np.float32)
    tgt = np.concatenate([b for _, b in groups]).astype(np.float32)
    return src, tgt, np.stack([np.arange(len(src))] * 2, 1)


@pytest.mark.parametrize("asked", [1, 2, 5])
def test_alternatives_equal_the_reference_runner_ups(asked):
    """The distinct runner-ups: hypotheses by inlier count, skipped near a kept one before
    and after their refit (5°, 2 distances), at most 4 refits per alternative asked for."""
    src, tgt, corr = _three_motions(np.random.default_rng(4))
    kw = dict(distance=0.05, compat_distance=0.05, nms_radius=0.5, k1=12, k2=8)
    got = lr.sc2(src, tgt, corr, **kw, alternatives=asked)
    want = reference.sc2(src, tgt, corr, **kw)
    counts, hyps = want["counts"], want["hypotheses"]
    order = sorted(
        (i for i in range(len(counts)) if counts[i] >= 0 and i != want["best"]),
        key=lambda i: (-counts[i], i),
    )
    kept, expect, refits = [got.transform], [], 4 * asked
    for i in order:
        if any(_near(k, hyps[i], 0.1) for k in kept):
            continue
        if refits == 0:
            break
        refits -= 1
        h, keep = _refit(src, tgt, corr, hyps[i], 0.05, 20, True)
        if any(_near(k, h, 0.1) for k in kept):
            continue
        kept.append(h)
        expect.append((h, keep))
        if len(expect) == asked:
            break
    assert len(got.alternatives) == min(asked, 2)  # two other motions; the noise fits none
    assert len(got.alternatives) == len(expect)
    for a, (h, keep) in zip(got.alternatives, expect, strict=True):
        np.testing.assert_allclose(a.transform, h, atol=1e-6)
        np.testing.assert_array_equal(a.inliers, keep)
        assert a.success and a.fitness == pytest.approx(keep.sum() / len(corr))
    assert sorted(int(a.inliers.sum()) for a in got.alternatives) == [80, 120][-asked:]
    alone = lr.sc2(src, tgt, corr, **kw)
    np.testing.assert_array_equal(alone.transform, got.transform)
    assert alone.alternatives == []
    with pytest.raises(ValueError, match="alternatives"):
        lr.sc2(src, tgt, corr, alternatives=-1)


def test_weighted_refit_is_more_precise_under_noise():
    """SC²-PCR's weighting pulls the fit towards the low-residual inliers."""
    errs = {False: [], True: []}
    for seed in range(6):
        rng = np.random.default_rng(10 + seed)
        src, tgt, corr, gt = _scene(rng, 400, 0.5)
        tgt[: len(tgt) // 2] += rng.normal(0, 0.03, (len(tgt) // 2, 3)).astype(np.float32)
        for w in errs:
            t = lr.sc2(src, tgt, corr, distance=0.1, weighted_refit=w).transform
            errs[w].append(np.linalg.norm(t[:3, 3] - gt[:3, 3]))
    assert np.mean(errs[True]) <= np.mean(errs[False])


def test_compatibility_matches_the_reference_bit_for_bit():
    rng = np.random.default_rng(4)
    src, tgt, corr, _ = _scene(rng, 150, 0.6)
    res = lr.sc2(src, tgt, corr, distance=0.1, k1=150, k2=150, seed_ratio=1.0)
    c = reference.sc2_compatibility(src.astype(np.float64), tgt.astype(np.float64), 0.1)
    want = reference.sc2(
        src,
        tgt,
        corr,
        distance=0.1,
        compat_distance=0.1,
        nms_radius=0.1,
        k1=150,
        k2=150,
        seed_ratio=1.0,
    )
    # With k1 = k2 = K a seed's set is the seed and every correspondence compatible with it.
    for s, got in zip(res.seeds, res.consensus, strict=True):
        assert sorted(got) == sorted([int(s), *np.flatnonzero(c[s]).tolist()])
    assert res.consensus == want["consensus"]


def test_same_result_on_any_thread_count(contaminated):
    src, tgt, corr, _ = contaminated(1, 0.95, 3)
    with lr.num_threads(1):
        one = lr.sc2(src, tgt, corr)
    with lr.num_threads(2):
        two = lr.sc2(src, tgt, corr)
    np.testing.assert_array_equal(one.transform, two.transform)
    np.testing.assert_array_equal(one.seeds, two.seeds)
    assert one.consensus == two.consensus


def test_estimate_and_register_take_the_estimator(contaminated):
    src, tgt, corr, gt = contaminated(0, 0.95, 0)
    reg = lr.estimate(src, tgt, corr, distance=0.05, estimator="sc2")
    assert isinstance(reg.ransac, lr.Sc2Result)
    assert rre(reg.transform, gt) < 1.0 and "sc2" in reg.timings
    with pytest.raises(ValueError, match="estimator"):
        lr.estimate(src, tgt, corr, estimator="magic")


def test_degenerate_and_bad_input():
    line = np.stack([np.linspace(0, 1, 30)] * 3, axis=1).astype(np.float32)
    corr = np.stack([np.arange(30), np.arange(30)], axis=1)
    res = lr.sc2(line, line, corr)
    assert not res.success and not res.inliers.any()
    np.testing.assert_array_equal(res.transform, np.eye(4))
    pts = np.zeros((5, 3), np.float32)
    three = np.array([[0, 0], [1, 1], [2, 2]])
    with pytest.raises(ValueError, match="at least 3"):
        lr.sc2(pts, pts, three[:2])
    with pytest.raises(ValueError, match="out of range"):
        lr.sc2(pts, pts, np.array([[0, 0], [1, 1], [9, 2]]))
    with pytest.raises(ValueError, match="k2"):
        lr.sc2(pts, pts, three, k1=4, k2=5)
    with pytest.raises(ValueError, match="k1"):
        lr.sc2(pts, pts, three, k1=10**9)
    with pytest.raises(ValueError, match="distance"):
        lr.sc2(pts, pts, three, distance=float("nan"))
    with pytest.raises(ValueError, match="seed_ratio"):
        lr.sc2(pts, pts, three, seed_ratio=2.0)
    with pytest.raises(TypeError):
        lr.sc2(pts, pts, three.astype(np.float64))
    nan = pts.copy()
    nan[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        lr.sc2(nan, pts, three)
    big = np.zeros((40_001, 2), np.int64)
    with pytest.raises(ValueError, match="at most 40000"):
        lr.sc2(pts, pts, big)
