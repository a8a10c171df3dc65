"""partition: the numpy reference, window invariants, order and thread invariance."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs import reference


def check_windows(win: lr.Windows, n: int, m: int) -> None:
    assert win.index.shape == (-(-n // m), m)
    flat = win.index.ravel()
    np.testing.assert_array_equal(np.sort(flat[flat >= 0]), np.arange(n))
    np.testing.assert_array_equal(flat[:n], win.order)
    assert np.all(flat[n:] == -1), "only the tail of the last window is padding"
    np.testing.assert_array_equal(win.mask, win.index >= 0)
    assert np.all(np.diff(win.hashes[win.order]) >= 0)


@pytest.mark.parametrize("scheme", lr.SCHEMES)
@pytest.mark.parametrize("seed", [0, 17])
def test_matches_numpy_reference_on_random_points(rng, scheme, seed):
    pts = rng.normal(size=(12_345, 3)).astype(np.float32) * [2.0, 1.0, 0.5]
    win = lr.partition(pts, 64, scheme=scheme, seed=seed)
    order, index, hashes = reference.partition(pts, 64, scheme=scheme, seed=seed)
    np.testing.assert_array_equal(win.order, order)
    np.testing.assert_array_equal(win.index, index)
    np.testing.assert_array_equal(win.hashes, hashes)
    check_windows(win, len(pts), 64)


@pytest.mark.parametrize("scheme", lr.SCHEMES)
def test_matches_numpy_reference_on_real_fragment(real_cloud, scheme):
    voxels = lr.voxel_downsample(real_cloud, 0.05)
    win = lr.partition(voxels, 128, scheme=scheme, seed=1)
    order, _, hashes = reference.partition(voxels, 128, scheme=scheme, seed=1)
    np.testing.assert_array_equal(win.order, order)
    np.testing.assert_array_equal(win.hashes, hashes)
    check_windows(win, len(voxels), 128)


@pytest.mark.parametrize(("bins", "rounds"), [(2, 1), (8, 3), (64, 4), (256, 6)])
def test_paper_parameters_match_reference(room, bins, rounds):
    win = lr.partition(room, 32, bins=bins, rounds=rounds, scheme="paper", seed=5)
    order, _, hashes = reference.partition(
        room, 32, bins=bins, rounds=rounds, scheme="paper", seed=5
    )
    np.testing.assert_array_equal(win.hashes, hashes)
    np.testing.assert_array_equal(win.order, order)
    assert hashes.min() >= 0 and hashes.max() < bins


def test_paper_hash_is_eq_2_literally(rng):
    """The voted bin, from S itself: argmax(cat(PS, -PS)) per round, then the mode."""
    pts = rng.uniform(-1, 1, size=(3000, 3)).astype(np.float32)
    s = lr.lsh_projections(16, 3, seed=9)
    assert s.shape == (3, 3, 8)
    centred = (pts.astype(np.float64) - reference.exact_mean(pts)).astype(np.float32)
    proj = [centred @ s[:, r] for r in range(3)]
    per_round = np.stack([np.argmax(np.concatenate([v, -v], 1), 1) for v in proj], axis=1)
    expect = []
    for row in per_round:
        values, counts = np.unique(row, return_counts=True)
        expect.append(values[np.argmax(counts)])  # np.unique sorts: ties go to the smallest
    win = lr.partition(pts, 16, bins=16, rounds=3, scheme="paper", seed=9)
    # matmul may round differently from the elementwise sum: allow a handful of near-ties.
    assert np.mean(win.hashes != np.array(expect)) < 1e-3


@pytest.mark.parametrize("scheme", lr.SCHEMES)
def test_input_order_does_not_change_the_windows(room, rng, scheme):
    pts = np.concatenate([room, room[:500]])  # exact duplicates too
    perm = rng.permutation(len(pts))
    a = lr.partition(pts, 64, scheme=scheme, seed=2)
    b = lr.partition(pts[perm], 64, scheme=scheme, seed=2)
    np.testing.assert_array_equal(pts[a.order], pts[perm][b.order])


@pytest.mark.parametrize("scheme", lr.SCHEMES)
def test_same_windows_on_any_thread_count(room, scheme):
    runs = []
    for n in (1, 2, 4):
        with lr.num_threads(n):
            runs.append(lr.partition(room, 128, scheme=scheme, seed=3).order)
    for r in runs[1:]:
        np.testing.assert_array_equal(r, runs[0])


def test_seed_changes_seeded_schemes_only(room):
    for scheme in lr.SCHEMES:
        a = lr.partition(room, 64, scheme=scheme, seed=1).order
        b = lr.partition(room, 64, scheme=scheme, seed=2).order
        assert (not np.array_equal(a, b)) == (scheme in ("paper", "lsh-hilbert")), scheme


def test_small_and_empty_inputs():
    win = lr.partition(np.zeros((0, 3), np.float32), 8)
    assert win.index.shape == (0, 8) and win.order.shape == (0,) and len(win) == 0
    pts = np.arange(15, dtype=np.float32).reshape(5, 3)
    win = lr.partition(pts, 8)
    assert win.index.shape == (1, 8)
    check_windows(win, 5, 8)
    win = lr.partition(pts[:1], 1)
    np.testing.assert_array_equal(win.index, [[0]])


def test_gather_and_compactness(room):
    win = lr.partition(room, 32)
    g = win.gather(room, fill=np.nan)
    assert g.shape == (win.num_windows, 32, 3)
    np.testing.assert_array_equal(g[win.mask], room[win.index[win.mask]])
    assert np.isnan(g[~win.mask]).all()
    radius = win.rms_radius(room)
    assert radius.shape == (win.num_windows,) and np.all(radius >= 0)
    index = np.random.default_rng(0).permutation(win.index.ravel()).reshape(win.index.shape)
    shuffled = lr.Windows(win.order, index, index >= 0, win.hashes, "random")
    assert radius.mean() < 0.5 * shuffled.rms_radius(room).mean()


def test_default_is_the_most_compact_scheme_on_real_data(real_cloud):
    """The default was chosen by this measurement (docs/windows.md); keep it honest."""
    voxels = lr.voxel_downsample(real_cloud, 0.05)
    radius = {
        s: float(lr.partition(voxels, 64, scheme=s).rms_radius(voxels).mean()) for s in lr.SCHEMES
    }
    assert min(radius, key=radius.get) == lr.DEFAULT_SCHEME, radius
