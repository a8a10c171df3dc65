"""Bad input raises ValueError/TypeError with the reason; panics become LahnetError."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs import _native

GOOD = np.random.default_rng(0).uniform(size=(100, 3)).astype(np.float32)


@pytest.mark.parametrize(
    ("points", "exc", "match"),
    [
        (np.zeros((5, 4)), ValueError, r"shape \(N, 3\), got \(5, 4\)"),
        (np.zeros(9), ValueError, r"shape \(N, 3\)"),
        (np.zeros((2, 3, 1)), ValueError, r"shape \(N, 3\)"),
        (np.array([["a", "b", "c"]]), TypeError, "real numeric"),
        (np.zeros((2, 3), dtype=complex), TypeError, "real numeric"),
        (np.array([[0, 0, 0], [1, np.nan, 0]], np.float32), ValueError, "row 1 holds NaN or Inf"),
        (np.array([[0, 0, np.inf]]), ValueError, "row 0 holds NaN or Inf"),
        (np.array([[1e39, 0, 0]]), ValueError, "NaN or Inf"),  # overflows float32
    ],
)
def test_bad_points(points, exc, match):
    with pytest.raises(exc, match=match):
        lr.voxel_downsample(points, 0.1)
    with pytest.raises(exc, match=match):
        lr.partition(points, 8)


@pytest.mark.parametrize(
    ("voxel", "exc"),
    [
        (0, ValueError),
        (-0.1, ValueError),
        (float("nan"), ValueError),
        (float("inf"), ValueError),
        ("0.1", TypeError),
        (None, TypeError),
        (True, TypeError),
    ],
)
def test_bad_voxel_size(voxel, exc):
    with pytest.raises(exc, match="voxel_size"):
        lr.voxel_downsample(GOOD, voxel)


def test_voxel_size_too_small_for_extent():
    with pytest.raises(ValueError, match="too small"):
        lr.voxel_downsample(np.array([[1e6, 0, 0]]), 1e-6)


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"window_size": 0}, ValueError, "window_size"),
        ({"window_size": -3}, ValueError, "window_size"),
        ({"window_size": 8.0}, TypeError, "window_size"),
        ({"bins": 7}, ValueError, "bins must be even"),
        ({"bins": 0}, ValueError, "bins"),
        ({"bins": 1 << 17}, ValueError, "bins"),
        ({"rounds": 0}, ValueError, "rounds"),
        ({"seed": -1}, ValueError, "seed"),
        ({"seed": 1 << 64}, ValueError, "seed"),
        ({"scheme": "octree"}, ValueError, "unknown scheme 'octree'"),
        ({"scheme": 3}, TypeError, "scheme"),
    ],
)
def test_bad_partition_arguments(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        lr.partition(GOOD, **kwargs)


def test_binding_checks_too():
    """The native layer validates on its own, for callers that bypass the wrappers."""
    with pytest.raises(ValueError, match="bins must be even"):
        _native.partition(GOOD, 8, 7, 4, "paper", 0)
    with pytest.raises(ValueError, match="window_size"):
        _native.partition(GOOD, 0, 64, 4, "paper", 0)
    with pytest.raises(ValueError, match="unknown scheme"):
        _native.partition(GOOD, 8, 64, 4, "nope", 0)
    with pytest.raises(ValueError, match="C-contiguous"):
        _native.voxel_downsample(np.asfortranarray(np.zeros((4, 3), np.float32)), 0.1)


@pytest.mark.parametrize(
    "view",
    [
        lambda a: a.astype(np.float64),
        lambda a: a.astype(np.float16),
        lambda a: np.asfortranarray(a),
        lambda a: np.repeat(a, 2, axis=0)[::2],  # strided rows
        lambda a: np.ascontiguousarray(a.T).T,  # transposed layout
        lambda a: (a * 100).astype(np.int32),
        lambda a: a.tolist(),
    ],
)
def test_any_real_dtype_and_layout(view):
    arr = view(GOOD)
    same = np.array(np.asarray(arr), dtype=np.float32, order="C")
    np.testing.assert_array_equal(lr.partition(arr, 16).order, lr.partition(same, 16).order)
    kept = lr.voxel_downsample(arr, 0.1)
    np.testing.assert_array_equal(kept, lr.voxel_downsample(same, 0.1))


def test_panic_is_caught_and_raised_as_lahnet_error():
    with pytest.raises(lr.LahnetError, match="deliberate test panic"):
        _native._panic_for_test()
    assert issubclass(lr.LahnetError, RuntimeError)
    # The interpreter and the pool survive.
    assert len(lr.partition(GOOD, 8).order) == 100


def test_set_num_threads_validates():
    with pytest.raises(ValueError):
        lr.set_num_threads(-1)
    with pytest.raises(TypeError):
        lr.set_num_threads(1.5)
