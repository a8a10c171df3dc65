"""The 3DMatch ground-truth files: ``gt.log`` (poses) and ``gt.info`` (information matrices).

Convention, handled here once: a ``gt.log`` record ``i j n`` holds the matrix that maps
fragment j into fragment i's frame (``p_i = T p_j``). lahnet's transforms map source to
target, so a record is the pair ``source = cloud_bin_j``, ``target = cloud_bin_i`` with
``transform = T`` as stored.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class GtRecord:
    """One record of a gt.log / gt.info file."""

    i: int
    j: int
    n: int
    matrix: npt.NDArray[np.float64]  # (4, 4) pose or (6, 6) information matrix

    @property
    def source(self) -> int:
        return self.j

    @property
    def target(self) -> int:
        return self.i


def _read_blocks(path: PathLike, rows: int) -> list[GtRecord]:
    path = Path(path)
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) % (rows + 1):
        raise ValueError(
            f"{path}: {len(lines)} lines is not a whole number of {rows + 1}-line records"
        )
    out = []
    for k in range(0, len(lines), rows + 1):
        head, body = lines[k], lines[k + 1 : k + 1 + rows]
        try:
            i, j, n = (int(v) for v in head[:3])
            m = np.array(body, dtype=np.float64)
        except ValueError as e:
            raise ValueError(f"{path}: bad record at line {k + 1}: {e}") from e
        if len(head) < 3 or m.shape != (rows, rows):
            raise ValueError(f"{path}: bad record at line {k + 1}")
        if not np.isfinite(m).all():
            raise ValueError(f"{path}: non-finite values in the record at line {k + 1}")
        out.append(GtRecord(i, j, n, m))
    return out


def read_gt_log(path: PathLike) -> list[GtRecord]:
    """Records of a gt.log: ``matrix`` maps fragment j (source) into fragment i (target)."""
    return _read_blocks(path, 4)


def read_gt_info(path: PathLike) -> list[GtRecord]:
    """Records of a gt.info: ``matrix`` is the 6x6 information matrix (order [t; rotation])."""
    return _read_blocks(path, 6)


def _write_blocks(path: PathLike, records: list[GtRecord], rows: int) -> None:
    with open(path, "w") as f:
        for r in records:
            f.write(f"{r.i}\t{r.j}\t{r.n}\n")
            for row in np.asarray(r.matrix, dtype=np.float64).reshape(rows, rows):
                f.write(" ".join(f"{v:.10e}" for v in row) + "\n")


def write_gt_log(path: PathLike, records: list[GtRecord]) -> None:
    """Writes records in the gt.log layout (e.g. estimated poses for the official tools)."""
    _write_blocks(path, records, 4)


def write_gt_info(path: PathLike, records: list[GtRecord]) -> None:
    """Writes 6x6 information matrices in the gt.info layout."""
    _write_blocks(path, records, 6)
