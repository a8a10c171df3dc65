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


def test_pcd_ascii_binary_and_compressed(tmp_path, rng):
    from lahnet_rs.io import write_pcd

    pts = rng.normal(size=(40, 3)).astype(np.float32)
    write_pcd(tmp_path / "b.pcd", pts)
    write_pcd(tmp_path / "a.pcd", pts, binary=False)
    np.testing.assert_array_equal(lr.read_points(tmp_path / "b.pcd"), pts)
    np.testing.assert_allclose(lr.read_points(tmp_path / "a.pcd"), pts, rtol=1e-6)
    # binary_compressed: fields stored one after another, LZF literal runs of <= 32 bytes.
    raw = b"".join(np.ascontiguousarray(pts[:, k]).tobytes() for k in range(3))
    lzf = b"".join(
        bytes([len(c) - 1]) + c for c in (raw[i : i + 32] for i in range(0, len(raw), 32))
    )
    header = (
        b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 40\nHEIGHT 1\n"
        b"POINTS 40\nDATA binary_compressed\n"
    )
    sizes = np.array([len(lzf), len(raw)], "<u4").tobytes()
    (tmp_path / "c.pcd").write_bytes(header + sizes + lzf)
    np.testing.assert_array_equal(lr.read_points(tmp_path / "c.pcd"), pts)
    (tmp_path / "cut.pcd").write_bytes(header + sizes + lzf[:-10])
    with pytest.raises(ValueError, match=r"cut\.pcd"):
        lr.read_points(tmp_path / "cut.pcd")
    data = (tmp_path / "b.pcd").read_bytes()
    (tmp_path / "short.pcd").write_bytes(data[:-7])
    with pytest.raises(ValueError, match="truncated"):
        lr.read_points(tmp_path / "short.pcd")
    (tmp_path / "nohead.pcd").write_bytes(b"garbage without a header")
    with pytest.raises(ValueError, match=r"nohead\.pcd"):
        lr.read_points(tmp_path / "nohead.pcd")


def test_lzf_back_references_and_lying_sizes():
    from lahnet_rs._native import lzf_decompress

    # "abc" literal, then a 6-byte reference 3 back (overlapping its own output).
    assert lzf_decompress(bytes([2]) + b"abc" + bytes([4 << 5, 2]), 9) == b"abcabcabc"
    with pytest.raises(ValueError, match="before the start"):
        lzf_decompress(bytes([4 << 5, 9]), 6)
    with pytest.raises(ValueError, match="cannot expand"):
        lzf_decompress(bytes([2]) + b"abc", 1 << 30)
    with pytest.raises(ValueError, match="beyond"):
        lzf_decompress(bytes([2]) + b"abc" + bytes([4 << 5, 2]), 5)


def test_pcd_compressed_size_lie_fails_fast(tmp_path):
    """A header that claims far more points than the compressed block holds is refused from
    the header alone (it used to be decompressed in full first: seconds per MB)."""
    head = (
        b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\n"
        b"HEIGHT 1\nPOINTS 10\nDATA binary_compressed\n"
    )
    block = bytes([31]) + bytes(32)
    lie = np.array([len(block), 10**9], dtype="<u4").tobytes()
    (tmp_path / "lie.pcd").write_bytes(head + lie + block * 30000)
    with pytest.raises(ValueError, match=r"lie\.pcd: PCD compressed data holds"):
        lr.read_points(tmp_path / "lie.pcd")
    short = np.array([len(block) * 5, 120], dtype="<u4").tobytes()
    (tmp_path / "short.pcd").write_bytes(head + short + block)
    with pytest.raises(ValueError, match="truncated"):
        lr.read_points(tmp_path / "short.pcd")


def test_pth_tensors_arrays_dicts_and_refusal(tmp_path, rng):
    import os

    import torch

    pts = rng.normal(size=(20, 3)).astype(np.float32)
    torch.save(torch.from_numpy(pts), tmp_path / "t.pth")
    torch.save(pts, tmp_path / "a.pth")
    torch.save({"points": pts.astype(np.float64)}, tmp_path / "d.pth")
    for name in ("t.pth", "a.pth", "d.pth"):
        np.testing.assert_allclose(lr.read_points(tmp_path / name), pts)

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo unsafe",))

    torch.save(Evil(), tmp_path / "evil.pth")
    with pytest.raises(ValueError, match=r"evil\.pth"):
        lr.read_points(tmp_path / "evil.pth")
    (tmp_path / "g.pth").write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"g\.pth"):
        lr.read_points(tmp_path / "g.pth")


def test_legacy_pth_without_unpickling(tmp_path, rng):
    """Pre-1.6 ``.pth`` files (Predator's 3DMatch fragments), which torch refuses under
    ``weights_only=True``: arrays, tensors (strided too) and dicts, read by lahnet's own
    restricted reader; a global outside the allow-list or a cut file is a ValueError."""
    import os

    import torch

    pts = rng.normal(size=(20, 3)).astype(np.float32)
    wide = torch.from_numpy(rng.normal(size=(20, 6)))
    objs = {
        "t.pth": torch.from_numpy(pts),
        "a.pth": pts.astype(np.float64),
        "d.pth": {"pcd": pts, "colors": np.zeros((20, 3))},
        "s.pth": {"points": wide[:, ::2]},
    }
    for name, obj in objs.items():
        torch.save(obj, tmp_path / name, _use_new_zipfile_serialization=False)
        assert (tmp_path / name).read_bytes()[:2] == b"\x80\x02"
    for name in ("t.pth", "a.pth", "d.pth"):
        np.testing.assert_allclose(lr.read_points(tmp_path / name), pts, rtol=1e-6)
    np.testing.assert_array_equal(
        lr.read_points(tmp_path / "s.pth"), wide[:, ::2].numpy().astype(np.float32)
    )
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    torch.save(Evil(), tmp_path / "evil.pth", _use_new_zipfile_serialization=False)
    with pytest.raises(ValueError, match=r"evil\.pth.*refusing.*mkdir"):
        lr.read_points(tmp_path / "evil.pth")
    assert not marker.exists()
    data = (tmp_path / "t.pth").read_bytes()
    for cut in (len(data) - 4, len(data) // 2, 10):
        (tmp_path / "cut.pth").write_bytes(data[:cut])
        with pytest.raises(ValueError, match=r"cut\.pth"):
            lr.read_points(tmp_path / "cut.pth")


def test_legacy_pth_from_python_2(tmp_path):
    """A Python 2 ``torch.save`` of a numpy array stores its raw bytes as a py2 str
    (SHORT_BINSTRING), which the reader decodes as latin1, as numpy.load does."""
    import pickle

    from lahnet_rs import legacy_pth

    arr = np.arange(6, dtype="<f4").reshape(2, 3)

    def s(b: bytes) -> bytes:  # SHORT_BINSTRING
        return b"U" + bytes([len(b)]) + b

    obj = (
        b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85q\x02"
        + s(b"b")
        + b"q\x03\x87q\x04Rq\x05(K\x01K\x02K\x03\x86q\x06cnumpy\ndtype\nq\x07"
        + s(b"f4")
        + b"q\x08K\x00K\x01\x87q\x09Rq\x0a(K\x03"
        + s(b"<")
        + b"q\x0bNNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tq\x0cb\x89"
        + s(arr.tobytes())
        + b"q\x0dtq\x0eb."
    )
    info = {"protocol_version": 1001, "little_endian": True, "type_sizes": {"int": 4}}
    head = b"".join(pickle.dumps(x, 2) for x in (legacy_pth.MAGIC, 1001, info))
    (tmp_path / "py2.pth").write_bytes(head + obj + pickle.dumps([], 2))
    np.testing.assert_array_equal(lr.read_points(tmp_path / "py2.pth"), arr)


def test_write_points_round_trips(tmp_path, rng):
    from lahnet_rs.io import write_points

    pts = rng.normal(size=(25, 3)).astype(np.float32)
    for suffix in ("ply", "pcd", "npy", "npz", "bin"):
        write_points(tmp_path / f"p.{suffix}", pts)
        np.testing.assert_array_equal(lr.read_points(tmp_path / f"p.{suffix}"), pts)
    with pytest.raises(ValueError, match="cannot write"):
        write_points(tmp_path / "p.xyz", pts)
