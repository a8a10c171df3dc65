"""Point-cloud readers: one ``read_points`` that dispatches on the file suffix.

Every reader returns (N, 3) float32 metres or raises ``ValueError`` naming the file and
the problem; a truncated or corrupt file never yields partial data.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import numpy.typing as npt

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
    """A KITTI velodyne scan: float32 records (x, y, z, reflectance)."""
    path = Path(path)
    size = path.stat().st_size
    if size % 16:
        raise ValueError(
            f"{path}: size {size} bytes is not a whole number of 16-byte KITTI records"
        )
    raw = np.fromfile(path, dtype="<f4")
    return np.ascontiguousarray(raw.reshape(-1, 4)[:, :3])


_READERS = {".ply": read_ply, ".npy": read_npy, ".npz": read_npz, ".bin": read_kitti_bin}


def read_points(path: PathLike) -> npt.NDArray[np.float32]:
    """Read a point cloud (.ply, .npy, .npz, KITTI .bin) as (N, 3) float32."""
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise ValueError(
            f"{path}: unsupported suffix {path.suffix!r}; expected one of {sorted(_READERS)}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return reader(path)
