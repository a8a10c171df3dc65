"""Plain numpy implementations of the geometry core's algorithms.

Slow but simple, written step by step from the paper and the Rust docs; the tests compare
the Rust core against them, and the benchmarks time the Rust core against them. Every
floating-point step is written in the same order as in Rust, so results agree exactly.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .geometry import lsh_projections, random_frame

MAX_BITS = 21
_CHUNK = 1 << 16  # points per block in the paper scheme (bounds the (n, l, m) temporaries)


def voxel_downsample(points: npt.ArrayLike, voxel_size: float) -> npt.NDArray[np.int64]:
    """Indices of the first point of every occupied voxel, ascending."""
    p = np.asarray(points, dtype=np.float32).astype(np.float64)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    coords = np.floor(p / voxel_size).astype(np.int64)
    _, first = np.unique(coords, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def exact_mean(p32: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """Order-independent mean: fixed-point values below 2^30 summed exactly in int64."""
    if len(p32) == 0:
        return np.zeros(3)
    max_abs = float(np.abs(p32).max())
    if max_abs == 0.0:
        return np.zeros(3)
    k = 30 - int(np.frexp(max_abs)[1])
    q = np.rint(p32.astype(np.float64) * 2.0**k).astype(np.int64)
    return q.sum(axis=0).astype(np.float64) / float(len(p32)) * 2.0**-k


def spread3(v):
    """Spreads the low 21 bits of ``v`` so that bit i lands on bit 3i. Only integer
    operators, so it serves numpy uint64 and torch int64 arrays alike."""
    x = v & 0x1FFFFF
    for shift, mask in (
        (32, 0x001F00000000FFFF),
        (16, 0x001F0000FF0000FF),
        (8, 0x100F00F00F00F00F),
        (4, 0x10C30C30C30C30C3),
        (2, 0x1249249249249249),
    ):
        x = (x | (x << shift)) & mask
    return x


def morton_xyz(x, y, z):
    """Bit interleave, x the most significant axis of every triple."""
    return (spread3(x) << 2) | (spread3(y) << 1) | spread3(z)


def hilbert_xyz(x, y, z, bits: int):
    """Hilbert index (Skilling 2004) of integer cell arrays, branch-free as in the core:
    ``0 - bit`` is all ones where a bit is set. Serves numpy uint64 and torch int64."""
    c = [x, y, z]
    for k in range(bits - 1, 0, -1):  # the bit q = 2^k, from the top down to 2
        p = (1 << k) - 1
        for i in range(3):
            ones = 0 - ((c[i] >> k) & 1)  # all ones where the bit is set
            t = (c[0] ^ c[i]) & p & ~ones
            c[0] = c[0] ^ ((p & ones) | t)
            c[i] = c[i] ^ t
    c[1] = c[1] ^ c[0]
    c[2] = c[2] ^ c[1]
    t = c[2] & 0
    for k in range(bits - 1, 0, -1):
        t = t ^ (((c[2] >> k) & 1) * ((1 << k) - 1))
    return morton_xyz(c[0] ^ t, c[1] ^ t, c[2] ^ t)


def morton(cells: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """Morton keys of (n, 3) cells."""
    return morton_xyz(cells[:, 0], cells[:, 1], cells[:, 2])


def hilbert(cells: npt.NDArray[np.uint64], bits: int) -> npt.NDArray[np.uint64]:
    """Hilbert keys of (n, 3) cells."""
    return hilbert_xyz(cells[:, 0], cells[:, 1], cells[:, 2], bits)


def grid_cells(
    p: npt.NDArray[np.float64], origin: npt.ArrayLike, side: float, bits: int
) -> npt.NDArray[np.uint64]:
    """``floor((p - origin) * (2^bits / side))`` clamped to the cube."""
    if side <= 0:
        return np.zeros(p.shape, dtype=np.uint64)
    top = float((1 << bits) - 1)
    q = np.floor((p - np.asarray(origin)) * (float(1 << bits) / side))
    return np.clip(q, 0.0, top).astype(np.uint64)


def _bounding_cells(p32: npt.NDArray[np.float32], bits: int) -> npt.NDArray[np.uint64]:
    lo, hi = p32.min(axis=0).astype(np.float64), p32.max(axis=0).astype(np.float64)
    return grid_cells(p32.astype(np.float64), lo, float((hi - lo).max()), bits)


def _vote(h: npt.NDArray[np.int64], bins: int) -> npt.NDArray[np.int64]:
    """Row-wise mode of (n, l) bins; ties to the smallest bin."""
    counts = (h[:, :, None] == h[:, None, :]).sum(axis=2)
    score = counts * bins + (bins - 1 - h)
    return np.take_along_axis(h, score.argmax(axis=1)[:, None], axis=1)[:, 0]


def cross_polytope(
    p32: npt.NDArray[np.float32], bins: int, rounds: int, seed: int
) -> npt.NDArray[np.int64]:
    """The paper's eq. 2: voted ``argmax(cat(PS, -PS))`` of centred points, in float32."""
    s = lsh_projections(bins, rounds, seed)
    c = (p32.astype(np.float64) - exact_mean(p32)).astype(np.float32)
    out = np.empty(len(c), dtype=np.int64)
    for start in range(0, len(c), _CHUNK):
        b = c[start : start + _CHUNK]
        v = b[:, 0, None, None] * s[0] + b[:, 1, None, None] * s[1] + b[:, 2, None, None] * s[2]
        h = np.concatenate([v, -v], axis=2).argmax(axis=2)
        out[start : start + len(b)] = _vote(h, bins)
    return out


def _lsh_hilbert(p32: npt.NDArray[np.float32], seed: int) -> npt.NDArray[np.uint64]:
    r, shift = random_frame(seed)
    p = p32.astype(np.float64)
    lo, hi = p32.min(axis=0).astype(np.float64), p32.max(axis=0).astype(np.float64)
    d = p - (lo + hi) * 0.5
    y = np.stack([r[i, 0] * d[:, 0] + r[i, 1] * d[:, 1] + r[i, 2] * d[:, 2] for i in range(3)], 1)
    rlo, rhi = y.min(axis=0), y.max(axis=0)
    extent = float((rhi - rlo).max())
    return hilbert(grid_cells(y, rlo - shift * extent, 2.0 * extent, MAX_BITS), MAX_BITS)


def _total_order_key(x: npt.NDArray[np.float32]) -> npt.NDArray[np.int32]:
    """Integers that sort like IEEE total order (Rust's ``f32::total_cmp``)."""
    bits = x.view(np.int32)
    return bits ^ ((bits >> 31) & np.int32(0x7FFFFFFF))


def partition_keys(
    points: npt.ArrayLike, *, bins: int = 64, rounds: int = 4, scheme: str, seed: int = 0
) -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.int64]]:
    """(sort key, reported hash) of every point."""
    p32 = np.ascontiguousarray(points, dtype=np.float32)
    if scheme == "paper":
        tb = min(MAX_BITS, (64 - int(bins - 1).bit_length()) // 3)
        h = cross_polytope(p32, bins, rounds, seed)
        tie = hilbert(_bounding_cells(p32, tb), tb)
        return (h.astype(np.uint64) << np.uint64(3 * tb)) | tie, h
    if scheme == "morton":
        key = morton(_bounding_cells(p32, MAX_BITS))
    elif scheme == "hilbert":
        key = hilbert(_bounding_cells(p32, MAX_BITS), MAX_BITS)
    elif scheme == "lsh-hilbert":
        key = _lsh_hilbert(p32, seed)
    else:
        raise ValueError(f"unknown scheme {scheme!r}")
    return key, key.astype(np.int64)


def partition(
    points: npt.ArrayLike,
    window_size: int = 128,
    *,
    bins: int = 64,
    rounds: int = 4,
    scheme: str,
    seed: int = 0,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(order, padded index (W, window_size), hashes), as ``lahnet_rs.partition``."""
    p32 = np.ascontiguousarray(points, dtype=np.float32)
    n = len(p32)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, np.zeros((0, window_size), dtype=np.int64), empty
    key, hashes = partition_keys(p32, bins=bins, rounds=rounds, scheme=scheme, seed=seed)
    tiebreak = [_total_order_key(p32[:, a].copy()) for a in (2, 1, 0)]
    order = np.lexsort((*tiebreak, key)).astype(np.int64)
    windows = -(-n // window_size)
    index = np.full(windows * window_size, -1, dtype=np.int64)
    index[:n] = order
    return order, index.reshape(windows, window_size), hashes


# -- spatial-compatibility estimation (rust/lahnet-core/src/sc2.rs) ----------------------


def _seq_sum(x: npt.NDArray[np.float64]) -> float:
    """Left-to-right sum (Rust's fold order; numpy's sum is pairwise)."""
    return float(np.cumsum(x)[-1]) if len(x) else 0.0


def _power(
    m: npt.NDArray[np.float64], iterations: int, zero: float, blocked: bool = False
) -> npt.NDArray[np.float64]:
    """Power iteration. ``blocked`` sums each row in the order of the core's spectral score:
    left to right within each 8 columns; a pairwise tree over the 8 sums of each 64 columns;
    those word sums into 4 partial sums by word index mod 4, left to right; then
    ``(p0 + p1) + (p2 + p3)``; and stops once settled, as the core does."""
    v = np.ones(len(m))

    def word_sum(w: npt.NDArray[np.float64]) -> float:
        w = np.concatenate([w, np.zeros(64 - len(w))])
        b = [_seq_sum(w[k : k + 8]) for k in range(0, 64, 8)]
        return ((b[0] + b[1]) + (b[2] + b[3])) + ((b[4] + b[5]) + (b[6] + b[7]))

    def row_sum(x: npt.NDArray[np.float64]) -> float:
        if not blocked:
            return _seq_sum(x)
        part = [0.0, 0.0, 0.0, 0.0]
        for n, a in enumerate(range(0, len(x), 64)):
            part[n % 4] += word_sum(x[a : a + 64])
        return (part[0] + part[1]) + (part[2] + part[3])

    for _ in range(iterations):
        w = np.array([row_sum(m[i] * v) if m[i].any() else 0.0 for i in range(len(m))])
        norm = np.sqrt(_seq_sum(w * w))
        if norm == 0:
            return np.full(len(m), zero)
        w = w / norm
        # the core's spectral score stops as SC2-PCR does (torch.allclose(new, last))
        settled = blocked and bool(np.all(np.abs(w - v) <= 1e-8 + 1e-5 * np.abs(v)))
        v = w
        if settled:
            break
    return v


def _edge_lengths(x: np.ndarray) -> npt.NDArray[np.float32]:
    """(K, K) pairwise lengths in single precision, ``(dx*dx + dy*dy) + dz*dz`` as in Rust."""
    x = x.astype(np.float32)
    d = x[:, None, :] - x[None, :, :]
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


def sc2_compatibility(p: np.ndarray, q: np.ndarray, compat_distance: float) -> np.ndarray:
    """(K, K) bool: ``| |p_i - p_j| - |q_i - q_j| | < compat_distance``, False on the diagonal
    (single precision, the order of operations of the Rust core)."""
    ds, dt = _edge_lengths(p), _edge_lengths(q)
    c = np.abs(ds - dt) < np.float32(compat_distance)
    np.fill_diagonal(c, False)
    return c


def sc2(
    src: npt.ArrayLike,
    tgt: npt.ArrayLike,
    corr: npt.ArrayLike,
    *,
    distance: float,
    compat_distance: float,
    nms_radius: float,
    seed_ratio: float = 0.2,
    k1: int = 30,
    k2: int = 20,
    power_iterations: int = 10,
) -> dict[str, object]:
    """The seeds, consensus sets, their hypotheses and the winner (before the refit), dense
    and step by step."""
    c_ = np.asarray(corr)
    p = np.asarray(src, np.float32)[c_[:, 0]].astype(np.float64)
    q = np.asarray(tgt, np.float32)[c_[:, 1]].astype(np.float64)
    k = len(p)
    c = sc2_compatibility(p, q, compat_distance)
    score = _power(c.astype(np.float64), power_iterations, 0.0, blocked=True)
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    local_max = [not np.any((d2[i] < nms_radius**2) & (score > score[i])) for i in range(k)]
    seeds = sorted((i for i in range(k) if local_max[i]), key=lambda i: (-score[i], i))
    seeds = seeds[: max(1, int(np.ceil(seed_ratio * k)))]
    ci = c.astype(np.int64)
    sets, hyps = [], []
    for s in seeds:
        cand = np.flatnonzero(c[s])
        sc2_row = (ci[s] @ ci)[cand]  # |{m : C_sm and C_mj}|
        order = sorted(range(len(cand)), key=lambda a: (-sc2_row[a], cand[a]))
        set1 = [s] + [int(cand[a]) for a in order[: k1 - 1]]
        inner = set1[1:]
        local = [sum(1 for x in inner if x != m and c[m, x]) for m in inner]
        order = sorted(range(len(inner)), key=lambda a: (-local[a], inner[a]))
        set2 = [s] + [inner[a] for a in order[: k2 - 1]]
        sets.append(set2)
        diff = (_edge_lengths(p[set2]) - _edge_lengths(q[set2])).astype(np.float64)
        m = np.maximum(1.0 - diff * diff / compat_distance**2, 0.0)
        np.fill_diagonal(m, 0.0)
        w = _power(m, power_iterations, 1.0)
        hyps.append(weighted_kabsch(p[set2], q[set2], w))
    counts = []
    for h in hyps:
        if h is None:
            counts.append(-1)
            continue
        r = (p @ h[:3, :3].T + h[:3, 3]) - q
        counts.append(int((np.sqrt((r * r).sum(1)) < distance).sum()))
    best = int(np.argmax(counts)) if counts and max(counts) >= 0 else None
    return {"seeds": seeds, "consensus": sets, "hypotheses": hyps, "counts": counts, "best": best}


def weighted_kabsch(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> npt.NDArray[np.float64] | None:
    """4x4 minimising ``sum w |R p + t - q|^2`` (proper rotation), None when degenerate."""
    if w.sum() <= 0:
        return None
    cp = (w[:, None] * p).sum(0) / w.sum()
    cq = (w[:, None] * q).sum(0) / w.sum()
    h = ((p - cp) * w[:, None]).T @ (q - cq)
    u, s, vt = np.linalg.svd(h)
    if s[1] <= 1e-9 * s[0]:
        return None
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, cq - r @ cp
    return t
