"""The result of a window partition, and window compactness."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Windows:
    """Points grouped into windows of ``window_size`` (paper §3.2, eq. 3).

    Attributes:
        order: (N,) int64, the input indices in window order (a permutation).
        index: (W, window_size) int64, ``order`` cut into rows; the last row padded with -1.
        mask: (W, window_size) bool, ``index >= 0``.
        hashes: (N,) int64, the hash of every input point; ``hashes[order]`` is sorted.
        scheme: the scheme that produced them.
    """

    order: npt.NDArray[np.int64]
    index: npt.NDArray[np.int64]
    mask: npt.NDArray[np.bool_]
    hashes: npt.NDArray[np.int64]
    scheme: str

    @property
    def window_size(self) -> int:
        return int(self.index.shape[1])

    @property
    def num_windows(self) -> int:
        return int(self.index.shape[0])

    def __len__(self) -> int:
        return self.num_windows

    def gather(self, values: npt.ArrayLike, fill: float = 0) -> np.ndarray:
        """``values`` (N, ...) per point as (W, window_size, ...), padding with ``fill``."""
        values = np.asarray(values)
        if values.shape[:1] != self.order.shape:
            raise ValueError(
                f"values must have {self.order.shape[0]} rows, got shape {values.shape}"
            )
        out = np.full(self.index.shape + values.shape[1:], fill, dtype=values.dtype)
        out[self.mask] = values[self.index[self.mask]]
        return out

    def rms_radius(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Per window, the RMS distance of its points to their centroid (metres)."""
        return window_rms_radius(points, self)


def window_rms_radius(points: npt.ArrayLike, windows: Windows) -> npt.NDArray[np.float64]:
    """Per window, the RMS distance of its (unpadded) points to their centroid."""
    pts = windows.gather(np.asarray(points, dtype=np.float64))
    mask = windows.mask[..., None]
    count = windows.mask.sum(axis=1)[:, None]
    centroid = (pts * mask).sum(axis=1) / count
    sq = (((pts - centroid[:, None, :]) ** 2) * mask).sum(axis=(1, 2))
    return np.sqrt(sq / count[:, 0])
