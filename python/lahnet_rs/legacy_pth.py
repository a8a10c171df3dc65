"""Torch's legacy ``.pth`` format (before PyTorch 1.6, or ``_use_new_zipfile_serialization=
False``), read without unpickling arbitrary objects and without torch.

Predator's and GeoTransformer's 3DMatch fragments are numpy arrays saved this way. Torch
itself refuses the format with ``weights_only=True`` (since 2.x), and ``weights_only=False``
would run whatever the pickle names. This reader allows only what ``torch.save`` of arrays,
tensors and dicts of them writes: numpy array and dtype reconstruction, typed storages and
``torch._utils._rebuild_tensor_v2``. Tensors come back as numpy arrays.

Layout (``torch.serialization._legacy_save``): five pickles in a row (magic number,
protocol version, system info, the object, the sorted storage keys), then for every key an
int64 element count and the storage's raw little-endian bytes.
"""

from __future__ import annotations

import codecs
import io
import pickle
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

MAGIC = 0x1950A86A20F9469CFC6C
PROTOCOL_VERSION = 1001

_STORAGE_DTYPES = {
    "DoubleStorage": "<f8",
    "FloatStorage": "<f4",
    "HalfStorage": "<f2",
    "LongStorage": "<i8",
    "IntStorage": "<i4",
    "ShortStorage": "<i2",
    "CharStorage": "i1",
    "ByteStorage": "u1",
    "BoolStorage": "?",
}


@dataclass
class _Storage:
    key: str
    dtype: np.dtype
    numel: int
    data: np.ndarray | None = None


@dataclass
class _Tensor:
    storage: _Storage
    offset: int
    size: tuple[int, ...]
    stride: tuple[int, ...]


def _rebuild_tensor(storage: Any, offset: Any, size: Any, stride: Any, *_rest: Any) -> _Tensor:
    if not isinstance(storage, _Storage):
        raise pickle.UnpicklingError("a tensor without a storage")
    return _Tensor(storage, int(offset), tuple(map(int, size)), tuple(map(int, stride)))


def numpy_reconstruct() -> Any:
    """numpy's array-unpickling function, under its numpy 2 or numpy 1 module."""
    mod = getattr(np, "_core", None) or np.core
    return mod.multiarray._reconstruct


class _Unpickler(pickle.Unpickler):
    def __init__(self, f: io.BufferedIOBase, storages: dict[str, _Storage]) -> None:
        # latin1: Python 2 pickles store numpy's raw bytes as str (as numpy.load reads them)
        super().__init__(f, encoding="latin1")
        self.storages = storages

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in (
            ("numpy.core.multiarray", "_reconstruct"),
            ("numpy._core.multiarray", "_reconstruct"),
        ):
            return numpy_reconstruct()
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if (module, name) == ("_codecs", "encode"):  # numpy pickles raw bytes as latin1 text
            return codecs.encode
        if (module, name) == ("collections", "OrderedDict"):
            return OrderedDict
        if module == "torch._utils" and name in ("_rebuild_tensor_v2", "_rebuild_tensor"):
            return _rebuild_tensor
        if module == "torch" and name in _STORAGE_DTYPES:
            return name
        raise pickle.UnpicklingError(f"refusing to load the global {module}.{name}")

    def persistent_load(self, pid: Any) -> _Storage:
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r:.80}")
        kind, key, numel = pid[1], str(pid[2]), int(pid[4])
        if kind not in _STORAGE_DTYPES:
            raise pickle.UnpicklingError(f"unknown storage type {kind!r:.40}")
        if len(pid) > 5 and pid[5] is not None:
            raise pickle.UnpicklingError("storage views (pre-1.0 files) are not supported")
        st = self.storages.setdefault(key, _Storage(key, np.dtype(_STORAGE_DTYPES[kind]), numel))
        if st.numel != numel or st.dtype != np.dtype(_STORAGE_DTYPES[kind]):
            raise pickle.UnpicklingError(f"storage {key!r} is declared twice differently")
        return st


def _resolve(obj: Any) -> Any:
    if isinstance(obj, _Tensor):
        st, itemsize = obj.storage, obj.storage.dtype.itemsize
        if len(obj.size) != len(obj.stride):
            raise pickle.UnpicklingError("a tensor's size and stride differ in length")
        if any(n == 0 for n in obj.size):
            return np.zeros(obj.size, st.dtype)
        need = obj.offset + sum((n - 1) * s for n, s in zip(obj.size, obj.stride, strict=True)) + 1
        if obj.offset < 0 or min(obj.stride, default=0) < 0 or need > st.numel:
            raise pickle.UnpicklingError("a tensor reaches past its storage")
        assert st.data is not None
        view = np.lib.stride_tricks.as_strided(
            st.data[obj.offset :], obj.size, [s * itemsize for s in obj.stride], writeable=False
        )
        return np.array(view)
    if isinstance(obj, dict):
        return {k: _resolve(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_resolve(v) for v in obj)
    if isinstance(obj, _Storage):
        raise pickle.UnpicklingError("a bare storage, not a tensor")
    return obj


def load(data: bytes) -> Any:
    """The object a legacy ``torch.save`` wrote, tensors as numpy arrays. Raises
    ``pickle.UnpicklingError`` (or ``EOFError``) on anything else."""
    try:
        return _load(data)
    except (pickle.UnpicklingError, EOFError):
        raise
    except Exception as e:  # a malformed pickle: wrong reduce arguments, bad state, ...
        raise pickle.UnpicklingError(f"malformed file ({type(e).__name__}: {e})") from None


def _load(data: bytes) -> Any:
    f = io.BytesIO(data)
    storages: dict[str, _Storage] = {}

    def plain() -> Any:
        return _Unpickler(f, storages).load()

    if plain() != MAGIC:
        raise pickle.UnpicklingError("not a torch file (bad magic number)")
    if plain() != PROTOCOL_VERSION:
        raise pickle.UnpicklingError("unsupported torch protocol version")
    info = plain()
    if isinstance(info, dict) and info.get("little_endian") is False:
        raise pickle.UnpicklingError("big-endian torch files are not supported")
    obj = plain()
    keys = plain()
    if not isinstance(keys, list) or sorted(map(str, keys)) != sorted(storages):
        raise pickle.UnpicklingError("storage keys do not match the object's storages")
    for key in map(str, keys):
        st = storages[key]
        head = f.read(8)
        if len(head) != 8 or int.from_bytes(head, "little", signed=True) != st.numel:
            raise pickle.UnpicklingError(f"storage {key!r}: bad or missing element count")
        raw = f.read(st.numel * st.dtype.itemsize)
        if len(raw) != st.numel * st.dtype.itemsize:
            raise EOFError(f"storage {key!r} is truncated")
        st.data = np.frombuffer(raw, st.dtype)
    return _resolve(obj)
