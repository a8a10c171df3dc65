"""Argument checks shared by the public wrappers: one clear exception per mistake."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import numpy.typing as npt


def as_points(points: Any, name: str = "points") -> npt.NDArray[np.float32]:
    """Any real array-like of shape (N, 3) as a C-contiguous float32 array (copied only when
    the dtype or layout differs)."""
    arr = np.asarray(points)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    with np.errstate(over="ignore"):  # values beyond float32 become inf, reported by the core
        return np.ascontiguousarray(arr, dtype=np.float32)


def number(value: Any, name: str) -> float:
    """A real number (not a bool, not a string) as float; range checks are the caller's."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    return float(value)


def positive_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


MAX_INT = 2**63 - 1  # what the core's 64-bit counters take


def integer(value: Any, name: str, *, minimum: int, maximum: int = MAX_INT) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    value = int(value)
    if not minimum <= value <= maximum:
        raise ValueError(f"{name} must be in [{minimum}, {maximum}], got {value}")
    return value


def known_keys(cls: Any, d: dict[str, Any], what: str) -> None:
    """Raises for keys of ``d`` that are not fields of the dataclass ``cls``."""
    from dataclasses import fields

    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {what} keys: {sorted(unknown)}")


def as_device(device: Any) -> Any:
    """A usable ``torch.device`` (CPU for None); unknown names and absent accelerators are a
    ValueError here rather than a torch RuntimeError deep inside the first forward pass."""
    import torch

    if device is None:
        return torch.device("cpu")
    if not isinstance(device, (str, torch.device)):
        raise TypeError(f"device must be a str or torch.device, got {type(device).__name__}")
    try:
        d = torch.device(device)
    except (RuntimeError, ValueError):
        raise ValueError(f"unknown device {device!r} (use cpu, cuda or cuda:N)") from None
    if d.type == "cpu":
        return d
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: CUDA is not available on this machine")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA devices")
        return d
    if d.type == "mps" and torch.backends.mps.is_available():
        return d
    raise ValueError(f"device {device!r} is not available (use cpu or cuda)")
