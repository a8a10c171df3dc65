"""voxel_downsample against the numpy reference, on random, synthetic and real clouds."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs import reference


@pytest.mark.parametrize("voxel", [0.01, 0.025, 0.3])
def test_matches_reference_on_random_points(rng, voxel):
    pts = rng.uniform(-2, 3, size=(20_000, 3)).astype(np.float32)
    kept, index = lr.voxel_downsample(pts, voxel, return_index=True)
    np.testing.assert_array_equal(index, reference.voxel_downsample(pts, voxel))
    np.testing.assert_array_equal(kept, pts[index])
    assert index.dtype == np.int64 and kept.dtype == np.float32


@pytest.mark.parametrize("voxel", [0.025, 0.05])
def test_matches_reference_on_real_fragment(real_cloud, voxel):
    index = lr.voxel_downsample(real_cloud, voxel, return_index=True)[1]
    np.testing.assert_array_equal(index, reference.voxel_downsample(real_cloud, voxel))
    # A 3DMatch fragment at 2.5 cm has tens of thousands of voxels, one point each.
    coords = np.floor(real_cloud[index].astype(np.float64) / voxel)
    assert len(np.unique(coords, axis=0)) == len(index)


def test_one_point_per_voxel_and_every_voxel_covered(room):
    kept, index = lr.voxel_downsample(room, 0.05, return_index=True)
    all_voxels = np.unique(np.floor(room.astype(np.float64) / 0.05), axis=0)
    kept_voxels = np.floor(kept.astype(np.float64) / 0.05)
    assert len(np.unique(kept_voxels, axis=0)) == len(kept) == len(all_voxels)
    assert np.all(np.diff(index) > 0), "kept points stay in input order"


def test_voxelize_returns_integer_coordinates(room):
    coords, index = lr.voxelize(room, 0.05)
    assert coords.dtype == np.int32 and coords.shape == (len(index), 3)
    np.testing.assert_array_equal(coords, np.floor(room[index].astype(np.float64) / 0.05))


def test_same_result_on_any_thread_count(room):
    results = []
    for n in (1, 2, 3):
        with lr.num_threads(n):
            assert lr.get_num_threads() == n
            results.append(lr.voxel_downsample(room, 0.02, return_index=True)[1])
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])


def test_empty_and_single_point():
    kept, index = lr.voxel_downsample(np.zeros((0, 3)), 0.1, return_index=True)
    assert kept.shape == (0, 3) and index.shape == (0,)
    kept = lr.voxel_downsample([[1.0, 2.0, 3.0]], 0.1)
    np.testing.assert_array_equal(kept, [[1.0, 2.0, 3.0]])
