"""read_points on real PLY fragments and on broken files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr


def test_real_fragment_matches_manifest(real_dir: Path):
    pts = lr.read_points(real_dir / "cloud_bin_0.ply")
    assert pts.shape == (258_342, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts.min(0), [-1.350, -1.446, 0.800], atol=2e-3)
    np.testing.assert_allclose(pts.max(0), [1.494, 0.690, 3.494], atol=2e-3)


def _write_ply(path: Path, pts: np.ndarray, binary: bool) -> None:
    from plyfile import PlyData, PlyElement

    vertex = np.array([tuple(p) for p in pts], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    PlyData([PlyElement.describe(vertex, "vertex")], text=not binary).write(str(path))


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, rng, binary):
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    _write_ply(tmp_path / "a.ply", pts, binary)
    np.testing.assert_array_equal(lr.read_points(tmp_path / "a.ply"), pts)


def test_truncated_binary_ply_is_an_error(tmp_path, rng):
    _write_ply(tmp_path / "a.ply", rng.normal(size=(200, 3)), binary=True)
    data = (tmp_path / "a.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 100])
    with pytest.raises(ValueError, match=r"cut\.ply"):
        lr.read_points(tmp_path / "cut.ply")


def test_garbage_files_are_errors(tmp_path):
    (tmp_path / "g.ply").write_bytes(b"\x00\x01garbage" * 10)
    (tmp_path / "g.npy").write_bytes(b"not numpy")
    (tmp_path / "g.npz").write_bytes(b"not a zip")
    (tmp_path / "g.bin").write_bytes(b"\x00" * 17)
    for name in ("g.ply", "g.npy", "g.npz", "g.bin"):
        with pytest.raises(ValueError, match=re.escape(name)):
            lr.read_points(tmp_path / name)
    with pytest.raises(ValueError, match="unsupported suffix"):
        lr.read_points(tmp_path / "x.xyz")
    with pytest.raises(FileNotFoundError):
        lr.read_points(tmp_path / "missing.ply")


def test_npy_npz_and_kitti_bin(tmp_path, rng):
    pts = rng.normal(size=(30, 3)).astype(np.float32)
    np.save(tmp_path / "a.npy", pts.astype(np.float64))
    np.savez(tmp_path / "b.npz", pcd=pts, color=np.zeros_like(pts))
    np.hstack([pts, np.ones((30, 1), np.float32)]).tofile(tmp_path / "c.bin")
    for name in ("a.npy", "b.npz", "c.bin"):
        np.testing.assert_array_equal(lr.read_points(tmp_path / name), pts)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"obj\.npy"):
        lr.read_points(tmp_path / "obj.npy")
