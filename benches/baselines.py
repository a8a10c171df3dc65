"""The partition algorithm written the way a numpy or torch user would vectorise it.

These are the comparison points of bench_geometry.py: the same steps as the Rust core
(centre, hash, vote, Hilbert tie key, sort, cut), each done with whole-array operations.
They are not bit-exact copies (``lahnet_rs.reference`` is): the mean is a plain float
mean, the projection a BLAS matmul, and ties between equal keys go to the sort's order.
``"paper-bins"`` is the cheapest reading of the paper: voted bins and a stable argsort, no
tie key; the benchmark also times lahnet's ``"paper"`` (which does more) against it.
"""

from __future__ import annotations

import numpy as np

from lahnet_rs import reference
from lahnet_rs.geometry import lsh_projections, random_frame

TIE_BITS = 19  # Hilbert tie-break bits beside 64 bins, as in the core
BITS = 21


def _chunk(order, window_size: int, xp):
    n = order.shape[0]
    w = -(-n // window_size)
    if xp is np:
        index = np.full(w * window_size, -1, dtype=np.int64)
    else:
        index = xp.full((w * window_size,), -1, dtype=xp.int64)
    index[:n] = order
    return index.reshape(w, window_size)


def _vote_np(h: np.ndarray, bins: int) -> np.ndarray:
    counts = (h[:, :, None] == h[:, None, :]).sum(axis=2)
    best = (counts * bins + (bins - 1 - h)).argmax(axis=1)
    return np.take_along_axis(h, best[:, None], axis=1)[:, 0]


def _cells_np(p: np.ndarray, bits: int) -> np.ndarray:
    lo, hi = p.min(0), p.max(0)
    return reference.grid_cells(p, lo, float((hi - lo).max()), bits)


def numpy_paper_bins(p32: np.ndarray, bins=64, rounds=4, seed=0) -> np.ndarray:
    """Eq. 2 vectorised: voted argmax(cat(PS, -PS)) of mean-centred points."""
    p = p32.astype(np.float64)
    s = lsh_projections(bins, rounds, seed)
    c = (p - p.mean(0)).astype(np.float32)
    v = (c @ s.reshape(3, -1)).reshape(len(c), rounds, bins // 2)
    return _vote_np(np.concatenate([v, -v], axis=2).argmax(axis=2), bins)


def numpy_partition(p32: np.ndarray, window_size: int, scheme: str, bins=64, rounds=4, seed=0):
    p = p32.astype(np.float64)
    if scheme in ("paper", "paper-bins"):
        h = numpy_paper_bins(p32, bins, rounds, seed)
        if scheme == "paper-bins":  # the literal paper: no tie key, ties in input order
            return _chunk(np.argsort(h, kind="stable"), window_size, np)
        tie = reference.hilbert(_cells_np(p, TIE_BITS), TIE_BITS)
        key = (h.astype(np.uint64) << np.uint64(3 * TIE_BITS)) | tie
    elif scheme == "hilbert":
        key = reference.hilbert(_cells_np(p, BITS), BITS)
    elif scheme == "morton":
        key = reference.morton(_cells_np(p, BITS))
    elif scheme == "lsh-hilbert":
        r, shift = random_frame(seed)
        y = (p - (p.min(0) + p.max(0)) * 0.5) @ r.T
        lo, hi = y.min(0), y.max(0)
        ext = float((hi - lo).max())
        key = reference.hilbert(reference.grid_cells(y, lo - shift * ext, 2 * ext, BITS), BITS)
    else:
        raise ValueError(scheme)
    return _chunk(np.argsort(key, kind="stable"), window_size, np)


def _hilbert_torch(cells, bits: int):
    return reference.hilbert_xyz(cells[:, 0], cells[:, 1], cells[:, 2], bits)


def _morton_torch(cells):
    return reference.morton_xyz(cells[:, 0], cells[:, 1], cells[:, 2])


def _cells_torch(p, bits: int, lo=None, side=None):
    import torch

    if lo is None:
        lo, hi = p.min(0).values, p.max(0).values
        side = float((hi - lo).max())
    q = torch.floor((p - lo) * (float(1 << bits) / side))
    return q.clamp(0, (1 << bits) - 1).to(torch.int64)


def torch_paper_bins(p, bins=64, rounds=4, seed=0):
    """Eq. 2 in torch, on a float64 tensor of points."""
    import torch

    s = torch.from_numpy(lsh_projections(bins, rounds, seed))
    c = (p - p.mean(0)).to(torch.float32)
    v = (c @ s.reshape(3, -1)).reshape(len(c), rounds, bins // 2)
    h = torch.cat([v, -v], dim=2).argmax(dim=2)
    counts = (h[:, :, None] == h[:, None, :]).sum(2)
    return h.gather(1, (counts * bins + (bins - 1 - h)).argmax(1, keepdim=True))[:, 0]


def torch_partition(p32: np.ndarray, window_size: int, scheme: str, bins=64, rounds=4, seed=0):
    import torch

    p = torch.from_numpy(p32).to(torch.float64)
    if scheme in ("paper", "paper-bins"):
        h = torch_paper_bins(p, bins, rounds, seed)
        if scheme == "paper-bins":  # the literal paper: no tie key, ties in input order
            return _chunk(torch.argsort(h, stable=True), window_size, torch)
        key = (h << (3 * TIE_BITS)) | _hilbert_torch(_cells_torch(p, TIE_BITS), TIE_BITS)
    elif scheme == "hilbert":
        key = _hilbert_torch(_cells_torch(p, BITS), BITS)
    elif scheme == "morton":
        key = _morton_torch(_cells_torch(p, BITS))
    elif scheme == "lsh-hilbert":
        r, shift = (torch.from_numpy(a) for a in random_frame(seed))
        y = (p - (p.min(0).values + p.max(0).values) * 0.5) @ r.T
        lo, hi = y.min(0).values, y.max(0).values
        ext = float((hi - lo).max())
        key = _hilbert_torch(_cells_torch(y, BITS, lo - shift * ext, 2 * ext), BITS)
    else:
        raise ValueError(scheme)
    return _chunk(torch.argsort(key, stable=True), window_size, torch)
