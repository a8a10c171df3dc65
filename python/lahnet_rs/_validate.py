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


def positive_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def integer(value: Any, name: str, *, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    value = int(value)
    if value < minimum or (maximum is not None and value > maximum):
        bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name} must be {bound}, got {value}")
    return value


def known_keys(cls: Any, d: dict[str, Any], what: str) -> None:
    """Raises for keys of ``d`` that are not fields of the dataclass ``cls``."""
    from dataclasses import fields

    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {what} keys: {sorted(unknown)}")
