"""Ground-truth files of the 3DMatch benchmark layout, shared by the synthetic writer and
the reader: gt.log, gt.info, gt_overlap.log per scene (reference/protocols.md §1)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..correspond import knn


def information_matrix(
    src_in_tgt: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    rng: np.random.Generator,
    *,
    radius: float = 0.006,
    cap: int = 5000,
) -> np.ndarray:
    """The 3DMatch toolbox's Σ (getGtInfoLog.m): over source points (already in the target
    frame, 1 cm grid) within ``radius`` of the target, at most ``cap`` drawn at random,
    ``Σ = Σ_q Gᵀ G`` with ``G = [I₃, -[q]ₓ]`` (parameter order [t; rotation])."""
    dist, _ = knn(tgt, src_in_tgt, 1)
    q = src_in_tgt[dist[:, 0] <= radius].astype(np.float64)
    if len(q) > cap:
        q = q[rng.choice(len(q), cap, replace=False)]
    n = len(q)
    s = q.sum(axis=0)
    sigma = np.zeros((6, 6))
    sigma[:3, :3] = n * np.eye(3)
    skew = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    sigma[:3, 3:] = -skew
    sigma[3:, :3] = skew
    # Σ_q [q]ₓᵀ[q]ₓ = Σ_q (|q|² I - q qᵀ)
    sigma[3:, 3:] = (q * q).sum() * np.eye(3) - q.T @ q
    return sigma


def write_overlap_log(path, rows: list[tuple[int, int, float]]) -> None:
    with open(path, "w") as f:
        for i, j, ov in rows:
            f.write(f"{i},{j},{ov:.4f}\n")


def read_overlap_log(path) -> dict[tuple[int, int], float]:
    out = {}
    for k, line in enumerate(open(path).read().splitlines()):
        if not line.strip():
            continue
        parts = line.replace(",", " ").split()
        try:
            out[(int(parts[0]), int(parts[1]))] = float(parts[2])
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{k + 1}: expected 'i,j,overlap', got {line!r}") from None
    return out
