"""Point-cloud readers and writers: ``read_points`` / ``write_points`` dispatch on the suffix.

Formats: PLY (ascii and binary, via plyfile), PCD (ascii, binary and binary_compressed),
``.npy``, ``.npz`` (``pcd`` as in FCGF's 3DMatch files, ``points`` or ``xyz``), ``.pth``
(a tensor, an array, or a dict with one of those keys; zip files loaded with
``weights_only=True``, legacy ones by a reader that allows only arrays and tensors),
and KITTI velodyne ``.bin`` (float32 x, y, z, reflectance).

Every reader returns (N, 3) float32 metres or raises ``ValueError`` naming the file and
the problem; a truncated or corrupt file never yields partial data.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import numpy.typing as npt

from . import _native, legacy_pth

PathLike = str | os.PathLike[str]


def _as_points(arr: np.ndarray, path: Path, what: str) -> npt.NDArray[np.float32]:
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{path}: {what} must have shape (N, >=3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: {what} is not numeric (dtype {arr.dtype})")
    return np.ascontiguousarray(arr[:, :3], dtype=np.float32)


def read_ply(path: PathLike) -> npt.NDArray[np.float32]:
    """x, y, z of the ``vertex`` element of an ascii or binary PLY file."""
    from plyfile import PlyData

    path = Path(path)
    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"]
        cols = [np.asarray(vertex[name]) for name in ("x", "y", "z")]
    except Exception as e:  # plyfile raises its own parse errors, KeyError, ValueError...
        raise ValueError(f"{path}: not a readable PLY point cloud ({e})") from e
    return _as_points(np.stack(cols, axis=1), path, "vertex x, y, z")


def read_npy(path: PathLike) -> npt.NDArray[np.float32]:
    """An (N, >=3) array saved with ``numpy.save``; pickled objects are refused."""
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npy array ({e})") from e
    return _as_points(arr, path, "array")


def read_npz(path: PathLike) -> npt.NDArray[np.float32]:
    """The ``pcd`` (FCGF's 3DMatch files), ``points`` or ``xyz`` array of an .npz archive."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            key = next((k for k in ("pcd", "points", "xyz") if k in z.files), None)
            if key is None:
                raise ValueError(f"no 'pcd', 'points' or 'xyz' array (has {z.files})")
            arr = z[key]
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError...
        raise ValueError(f"{path}: not a readable .npz point cloud ({e})") from e
    return _as_points(arr, path, "array")


def read_kitti_bin(path: PathLike) -> npt.NDArray[np.float32]:
    """A KITTI velodyne scan: float32 records (x, y, z, reflectance); x, y, z only."""
    return np.ascontiguousarray(read_kitti_scan(path)[:, :3])


def read_kitti_scan(path: PathLike) -> npt.NDArray[np.float32]:
    """A KITTI velodyne scan with its reflectance: (N, 4) float32."""
    path = Path(path)
    size = path.stat().st_size
    if size % 16:
        raise ValueError(
            f"{path}: size {size} bytes is not a whole number of 16-byte KITTI records"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}


def _pcd_header(data: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise ValueError(f"{path}: PCD header has no DATA line")
        line = data[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            return header, pos


def read_pcd(path: PathLike) -> npt.NDArray[np.float32]:
    """x, y, z of a PCD file (PCL's format v0.7): ascii, binary or binary_compressed."""
    path = Path(path)
    data = path.read_bytes()
    try:
        header, pos = _pcd_header(data, path)
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        n = (
            int(header["POINTS"][0])
            if "POINTS" in header
            else (int(header["WIDTH"][0]) * int(header["HEIGHT"][0]))
        )
        mode = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise ValueError(f"{path}: malformed PCD header ({e})") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise ValueError(f"{path}: PCD FIELDS, SIZE, TYPE and COUNT differ in length")
    if not all(k in fields for k in ("x", "y", "z")):
        raise ValueError(f"{path}: PCD has no x, y, z fields (has {fields})")
    try:
        kinds = [_PCD_TYPES[(t.upper(), s)] for t, s in zip(types, sizes, strict=True)]
    except KeyError as e:
        raise ValueError(f"{path}: unsupported PCD field type {e}") from None
    body = data[pos:]
    if mode == "ascii":
        rows = [
            ln.split() for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()
        ]
        width = sum(counts)
        if len(rows) != n or any(len(r) != width for r in rows):
            raise ValueError(f"{path}: PCD ascii data has {len(rows)} rows, header says {n}")
        try:
            table = np.array(rows, dtype=np.float64)
        except ValueError as e:
            raise ValueError(f"{path}: PCD ascii data is not numeric ({e})") from None
        offs = np.cumsum([0, *counts])
        cols = [table[:, offs[fields.index(k)]] for k in ("x", "y", "z")]
        return _as_points(np.stack(cols, axis=1), path, "x, y, z")
    if mode == "binary":
        dtype = np.dtype(
            [(f, "<" + k, (c,)) for f, k, c in zip(fields, kinds, counts, strict=True)]
        )
        if len(body) < n * dtype.itemsize:
            raise ValueError(
                f"{path}: PCD binary data is truncated: {len(body)} bytes for {n} points "
                f"of {dtype.itemsize}"
            )
        rec = np.frombuffer(body, dtype=dtype, count=n)
        cols = [rec[k][:, 0] for k in ("x", "y", "z")]
        return _as_points(np.stack(cols, axis=1), path, "x, y, z")
    if mode == "binary_compressed":
        if len(body) < 8:
            raise ValueError(f"{path}: PCD compressed data is truncated")
        csize, usize = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
        point_bytes = sum(s * c for s, c in zip(sizes, counts, strict=True))
        if usize != n * point_bytes:  # checked before any work: the header may lie
            raise ValueError(
                f"{path}: PCD compressed data holds {usize} bytes, the header's {n} points "
                f"of {point_bytes} bytes need {n * point_bytes}"
            )
        if csize > len(body) - 8:
            raise ValueError(f"{path}: PCD compressed data is truncated")
        try:
            raw = _native.lzf_decompress(body[8 : 8 + csize], usize)
        except ValueError as e:
            raise ValueError(f"{path}: corrupt PCD compressed data ({e})") from None
        cols = {}
        off = 0
        for f, k, s, c in zip(fields, kinds, sizes, counts, strict=True):
            nbytes = n * s * c
            if off + nbytes > len(raw):
                raise ValueError(f"{path}: PCD compressed data is too short for {n} points")
            cols[f] = np.frombuffer(raw[off : off + nbytes], dtype="<" + k).reshape(n, c)[:, 0]
            off += nbytes
        return _as_points(np.stack([cols[k] for k in ("x", "y", "z")], axis=1), path, "x, y, z")
    raise ValueError(f"{path}: unknown PCD DATA mode {mode!r}")


def _numpy_globals() -> list:
    """What ``torch.save`` of a numpy array pickles: array reconstruction and dtypes only
    (under numpy 2 and numpy 1 module names), allowed for ``weights_only`` loading."""
    rec = legacy_pth.numpy_reconstruct()
    dtypes = [
        type(np.dtype(t))
        for t in ("f4", "f8", "f2", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "?")
    ]
    return [rec, (rec, "numpy.core.multiarray._reconstruct"), np.ndarray, np.dtype, *dtypes]


def read_pth(path: PathLike) -> npt.NDArray[np.float32]:
    """A ``.pth`` holding a tensor or array (N, >=3), or a dict with ``points``/``pcd``/``xyz``
    (Predator's and GeoTransformer's 3DMatch files); never unpickles arbitrary objects.

    Zip-format files go through ``torch.load(weights_only=True)``; legacy (pre-1.6) files,
    which torch no longer loads that way, through :mod:`lahnet_rs.legacy_pth`."""
    import pickle

    path = Path(path)
    try:
        data = path.read_bytes()
        if data[:4] == b"PK\x03\x04":
            import torch

            with torch.serialization.safe_globals(_numpy_globals()):
                obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
            if isinstance(obj, torch.Tensor):
                obj = obj.detach().cpu().numpy()
            elif isinstance(obj, dict):
                obj = {
                    k: v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v
                    for k, v in obj.items()
                }
        else:
            obj = legacy_pth.load(data)
    except (RuntimeError, pickle.UnpicklingError, EOFError, OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable .pth point cloud ({e})") from None
    if isinstance(obj, dict):
        key = next((k for k in ("points", "pcd", "xyz") if k in obj), None)
        if key is None:
            raise ValueError(f"{path}: dict has no 'points', 'pcd' or 'xyz' (has {list(obj)})")
        obj = obj[key]
    if not isinstance(obj, np.ndarray):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, not a tensor or array")
    return _as_points(obj, path, "array")


_READERS = {
    ".ply": read_ply,
    ".pcd": read_pcd,
    ".npy": read_npy,
    ".npz": read_npz,
    ".pth": read_pth,
    ".bin": read_kitti_bin,
}


class MissingFileError(FileNotFoundError, ValueError):
    """A named file does not exist: a FileNotFoundError that is also the ValueError of the
    library's error contract (docs/errors.md)."""


def read_points(path: PathLike, *, drop_nonfinite: bool = False) -> npt.NDArray[np.float32]:
    """Read a point cloud (.ply, .pcd, .npy, .npz, .pth, KITTI .bin) as (N, 3) float32.

    NaN / Inf points (organised scans mark missing pixels so) are refused with a ValueError
    unless ``drop_nonfinite``, which removes them."""
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise ValueError(
            f"{path}: unsupported suffix {path.suffix!r}; expected one of {sorted(_READERS)}"
        )
    if not path.is_file():
        raise MissingFileError(f"{path}: no such file")
    pts = reader(path)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        if not drop_nonfinite:
            raise ValueError(
                f"{path}: {int((~finite).sum())} of {len(pts)} points are NaN or Inf; pass "
                "drop_nonfinite=True to drop them"
            )
        pts = np.ascontiguousarray(pts[finite])
    return pts


def write_ply(path: PathLike, points: npt.ArrayLike) -> None:
    """Binary little-endian PLY with float x, y, z (the 3DMatch fragments' format)."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pts)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(pts[:, :3].tobytes())


def write_pcd(path: PathLike, points: npt.ArrayLike, *, binary: bool = True) -> None:
    """PCD v0.7 with float x, y, z, binary or ascii."""
    pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype="<f4")
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
        "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        if binary:
            f.write(pts.tobytes())
        else:
            np.savetxt(f, pts, fmt="%.8g")


def write_points(path: PathLike, points: npt.ArrayLike) -> None:
    """Writes (N, 3) points by suffix: .ply (binary), .pcd (binary), .npy, .npz (key
    ``pcd``), .bin (KITTI: (N, 4) with reflectance, or (N, 3) padded with zeros)."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must have shape (N, >=3), got {pts.shape}")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        write_ply(path, pts)
    elif suffix == ".pcd":
        write_pcd(path, pts)
    elif suffix == ".npy":
        np.save(path, pts[:, :3])
    elif suffix == ".npz":
        np.savez(path, pcd=pts[:, :3])
    elif suffix == ".bin":
        rec = pts[:, :4] if pts.shape[1] >= 4 else np.pad(pts[:, :3], ((0, 0), (0, 1)))
        np.ascontiguousarray(rec, dtype="<f4").tofile(path)
    else:
        raise ValueError(f"{path}: cannot write suffix {path.suffix!r}")
