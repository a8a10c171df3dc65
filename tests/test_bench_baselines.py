"""The benchmark's numpy/torch baselines compute the same windows as the Rust core, so the
timings in benches/bench_geometry.py compare like with like."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr

_spec = importlib.util.spec_from_file_location(
    "baselines", Path(__file__).resolve().parents[1] / "benches" / "baselines.py"
)
baselines = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(baselines)


@pytest.mark.parametrize("scheme", [s for s in lr.SCHEMES if s != "paper"])
def test_baselines_give_the_core_windows(room, scheme):
    pts = lr.voxel_downsample(room, 0.02)
    expect = lr.partition(pts, 64, scheme=scheme).index
    np.testing.assert_array_equal(baselines.numpy_partition(pts, 64, scheme), expect)
    torch = pytest.importorskip("torch")
    got = baselines.torch_partition(pts, 64, scheme)
    assert isinstance(got, torch.Tensor)
    np.testing.assert_array_equal(got.numpy(), expect)


def test_paper_baselines_compute_the_core_bins(room):
    """BLAS may round a projection differently from the core's elementwise sum, which can
    flip a near-tie: allow a few in a thousand."""
    pts = lr.voxel_downsample(room, 0.02)
    hashes = lr.partition(pts, 64, scheme="paper").hashes
    assert np.mean(baselines.numpy_paper_bins(pts) != hashes) < 1e-3
    torch = pytest.importorskip("torch")
    got = baselines.torch_paper_bins(torch.from_numpy(pts).double()).numpy()
    assert np.mean(got != hashes) < 1e-3


def test_paper_bins_baseline_sorts_by_the_voted_bin(room):
    pts = lr.voxel_downsample(room, 0.02)
    bins = baselines.numpy_paper_bins(pts)
    index = baselines.numpy_partition(pts, 64, "paper-bins")
    order = index[index >= 0]
    np.testing.assert_array_equal(np.sort(order), np.arange(len(pts)))
    assert np.all(np.diff(bins[order]) >= 0)
