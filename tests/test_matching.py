"""mutual_matches against a brute-force loop (same float32 sums, ties to the lowest index)."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr


def brute_nn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a.astype(np.float32), b.astype(np.float32)
    acc = np.zeros((len(a), len(b)), dtype=np.float32)
    for k in range(a.shape[1]):  # summed over k in order, as the core does
        d = a[:, None, k] - b[None, :, k]
        acc += d * d
    return acc.argmin(axis=1)  # first index of the minimum


def brute_matches(a, b, mutual):
    fwd, bwd = brute_nn(a, b), brute_nn(b, a)
    i = np.arange(len(a))
    keep = bwd[fwd] == i if mutual else np.ones(len(a), bool)
    return np.stack([i[keep], fwd[keep]], axis=1)


@pytest.mark.parametrize("mutual", [True, False])
@pytest.mark.parametrize(("n", "m", "dim"), [(300, 257, 32), (64, 1000, 8), (5, 3, 1)])
def test_equals_brute_force_with_many_ties(rng, n, m, dim, mutual):
    a = rng.integers(0, 3, size=(n, dim)).astype(np.float32)  # a coarse grid: ties everywhere
    b = rng.integers(0, 3, size=(m, dim)).astype(np.float32)
    got = lr.mutual_matches(a, b, mutual=mutual)
    np.testing.assert_array_equal(got, brute_matches(a, b, mutual))


def test_equals_brute_force_on_unit_features(rng):
    a = rng.normal(size=(700, 32)).astype(np.float32)
    b = rng.normal(size=(650, 32)).astype(np.float32)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_array_equal(lr.mutual_matches(a, b), brute_matches(a, b, True))


def test_real_fragments_as_3d_features(real_dir):
    a = lr.voxel_downsample(lr.read_points(real_dir / "cloud_bin_0.ply"), 0.1)
    b = lr.voxel_downsample(lr.read_points(real_dir / "cloud_bin_1.ply"), 0.1)
    np.testing.assert_array_equal(lr.mutual_matches(a, b), brute_matches(a, b, True))


def test_same_result_on_any_thread_count(rng):
    a = rng.normal(size=(2000, 16)).astype(np.float32)
    b = rng.normal(size=(1500, 16)).astype(np.float32)
    with lr.num_threads(1):
        one = lr.mutual_matches(a, b)
    with lr.num_threads(3):
        three = lr.mutual_matches(a, b)
    np.testing.assert_array_equal(one, three)


def test_bad_and_empty_input():
    a = np.zeros((4, 8), np.float32)
    with pytest.raises(ValueError, match="dimensions differ"):
        lr.mutual_matches(a, np.zeros((4, 7)))
    with pytest.raises(ValueError, match="NaN"):
        lr.mutual_matches(np.full((2, 8), np.nan), a)
    with pytest.raises(ValueError, match="shape"):
        lr.mutual_matches(np.zeros(8), a)
    with pytest.raises(TypeError):
        lr.mutual_matches(np.array([["x"] * 8]), a)
    assert lr.mutual_matches(np.zeros((0, 8)), a).shape == (0, 2)


@pytest.mark.parametrize(("n", "m", "dim"), [(300, 257, 32), (64, 1000, 8), (5, 3, 1)])
def test_two_way_is_the_union_of_both_directions(rng, n, m, dim):
    a = rng.integers(0, 3, size=(n, dim)).astype(np.float32)
    b = rng.integers(0, 3, size=(m, dim)).astype(np.float32)
    fwd = {(i, j) for i, j in brute_matches(a, b, False)}
    bwd = {(i, j) for j, i in brute_matches(b, a, False)}
    got = lr.two_way_matches(a, b)
    assert got.dtype == np.int64 and got.shape[1] == 2
    assert [tuple(p) for p in got] == sorted(fwd | bwd)
    assert max(n, m) <= len(got) <= n + m


def test_two_way_bad_and_empty_input():
    a = np.zeros((4, 8), np.float32)
    with pytest.raises(ValueError, match="dimensions differ"):
        lr.two_way_matches(a, np.zeros((4, 7)))
    with pytest.raises(ValueError, match="NaN"):
        lr.two_way_matches(a, np.full((2, 8), np.nan))
    with pytest.raises(TypeError):
        lr.two_way_matches(a, np.ones((2, 8), complex))
    assert lr.two_way_matches(np.zeros((0, 8)), a).shape == (0, 2)


@pytest.mark.parametrize(
    ("n", "m", "dim", "k"), [(300, 257, 32, 3), (64, 1000, 8, 2), (5, 3, 1, 4)]
)
def test_top_k_equals_a_stable_sort_of_the_exact_distances(rng, n, m, dim, k):
    """Ties are common on a coarse grid: they go to the lowest target index."""
    a = rng.integers(0, 3, size=(n, dim)).astype(np.float32)
    b = rng.integers(0, 3, size=(m, dim)).astype(np.float32)
    d = ((a[:, None, :] - b[None]) ** 2).sum(-1)  # small integers: exact in any order
    kk = min(k, m)
    want = np.argsort(d, axis=1, kind="stable")[:, :kk]
    got = lr.top_k_matches(a, b, k)
    assert got.dtype == np.int64 and got.shape == (n * kk, 2)
    np.testing.assert_array_equal(got[:, 0], np.repeat(np.arange(n), kk))
    np.testing.assert_array_equal(got[:, 1].reshape(n, kk), want)
    np.testing.assert_array_equal(got[::kk], brute_matches(a, b, False))


def test_top_k_bad_and_empty_input():
    a = np.zeros((4, 8), np.float32)
    with pytest.raises(ValueError, match="dimensions differ"):
        lr.top_k_matches(a, np.zeros((4, 7)), 2)
    with pytest.raises(ValueError, match="NaN"):
        lr.top_k_matches(a, np.full((2, 8), np.nan), 2)
    with pytest.raises(ValueError, match="k"):
        lr.top_k_matches(a, a, 0)
    with pytest.raises(TypeError):
        lr.top_k_matches(a, a, 1.5)
    assert lr.top_k_matches(np.zeros((0, 8)), a, 3).shape == (0, 2)
    assert lr.top_k_matches(a, np.zeros((0, 8)), 3).shape == (0, 2)
