"""Candidate yaws from walls: once two clouds are levelled (:mod:`lahnet_rs.up`), their
vertical surfaces' normals lie in the horizontal plane, and the yaw that turns one cloud
onto the other shifts the histogram of those normals' directions by that yaw. So the
peaks of the two histograms' circular cross-correlation are the likely yaws. A planar
normal's sign is unknown, so directions are folded to [0°, 180°) and every peak ``d``
stands for two yaws, ``d`` and ``d + 180°``. Rooms are mostly rectangular: the two highest
peaks (one 90° from the other in such a room) give four candidates, against the twelve of a
30° grid, and each is a degree or two from a wall-aligned yaw instead of up to 15°
(on the redkitchen dev-train pairs one of the four was within 10° of the true yaw on
every 3DMatch and 3DLoMatch pair: ``scripts/yaw_prior.py``; docs/evaluation.md, "Yaw
prior")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A normal is a wall's when it is within this many degrees of horizontal.
WALL_DEG = 20.0
#: Histogram bins over the folded [0°, 180°) range (1° each), and the Gaussian smoothing
#: (standard deviation, degrees) that lets nearly parallel walls share a peak.
BINS = 180
SMOOTH_DEG = 3.0
#: Peaks kept (each gives two yaws) and the least separation of two of them.
PEAKS = 2
PEAK_SEPARATION_DEG = 20.0
#: The prior is used only when each cloud has this many wall normals and the highest
#: peak reaches this multiple of the correlation's mean: a flat correlation (no walls, or
#: walls in every direction) says nothing, and the grid is searched instead. The least
#: peak ratio on the dev-train pairs was 2.5 (``scripts/yaw_prior.py``).
MIN_WALLS = 100
MIN_PEAK_RATIO = 2.0


@dataclass(frozen=True)
class YawPrior:
    """The candidate yaws (degrees, the highest peak's pair first), the correlation's peak
    ratio (highest / mean) and each cloud's wall-normal count; ``usable`` says whether the
    prior is trusted (see ``MIN_WALLS``, ``MIN_PEAK_RATIO``)."""

    yaws: tuple[float, ...]
    peak_ratio: float
    walls: tuple[int, int]

    @property
    def usable(self) -> bool:
        return min(self.walls) >= MIN_WALLS and self.peak_ratio >= MIN_PEAK_RATIO


def yaw_gap(a: float, b: float) -> float:
    """The angle (degrees, 0 to 180) between the yaws ``a`` and ``b`` (degrees)."""
    d = abs(float(a) - float(b)) % 360.0
    return min(d, 360.0 - d)


def wall_histogram(normals: np.ndarray, leveling: np.ndarray, axis: int = 1) -> np.ndarray:
    """The smoothed histogram (``BINS``) of the wall normals' folded directions once
    ``leveling`` (3, 3) turns the cloud's up onto coordinate ``axis``. A yaw by ``t`` about
    the axis (:func:`lahnet_rs.rotation_search.yaw_rotations`) moves direction ``phi`` to
    ``phi + t``."""
    i, j = [a for a in range(3) if a != axis]
    n = np.asarray(normals, np.float64).reshape(-1, 3) @ np.asarray(leveling).T
    wall = np.abs(n[:, axis]) < np.sin(np.radians(WALL_DEG))
    phi = np.degrees(np.arctan2(n[wall, j], n[wall, i])) % 180.0
    h = np.bincount((phi * BINS / 180.0).astype(int) % BINS, minlength=BINS).astype(np.float64)
    return _smooth(h)


def _smooth(h: np.ndarray) -> np.ndarray:
    """Circular Gaussian smoothing of a folded histogram (by FFT: the kernel wraps)."""
    f = np.fft.rfftfreq(len(h)) * len(h)  # cycles per 180°
    sigma = SMOOTH_DEG * len(h) / 180.0  # in bins
    kernel = np.exp(-2.0 * (np.pi * f * sigma / len(h)) ** 2)
    return np.fft.irfft(np.fft.rfft(h) * kernel, len(h))


def prior(source_hist: np.ndarray, target_hist: np.ndarray) -> YawPrior:
    """The candidate yaws that turn the source's walls onto the target's: the ``PEAKS``
    highest peaks of ``C(t) = sum_phi h_t(phi) h_s(phi - t)``, each as ``t`` and ``t + 180``."""
    hs, ht = np.asarray(source_hist, np.float64), np.asarray(target_hist, np.float64)
    # circular cross-correlation by FFT: C(t) = sum_phi ht(phi) hs(phi - t)
    c = np.fft.irfft(np.fft.rfft(ht) * np.conj(np.fft.rfft(hs)), len(hs))
    mean = float(c.mean())
    ratio = float(c.max() / mean) if mean > 0 else 0.0
    walls = (round(float(hs.sum())), round(float(ht.sum())))
    yaws = [y for t in _peaks(c) for y in (t, t + 180.0)]
    return YawPrior(tuple(yaws), ratio, walls)


def _peaks(c: np.ndarray) -> list[float]:
    """Up to ``PEAKS`` local maxima of the circular ``c``, highest first, each at least
    ``PEAK_SEPARATION_DEG`` from a higher one (degrees)."""
    n = len(c)
    step = 180.0 / n
    local = np.flatnonzero((c >= np.roll(c, 1)) & (c >= np.roll(c, -1)) & (c > 0))
    out: list[float] = []
    for k in local[np.argsort(-c[local], kind="stable")]:
        t = (float(k) + _vertex(c[k - 1], c[k], c[(k + 1) % n])) * step % 180.0
        if all(min(abs(t - u), 180.0 - abs(t - u)) >= PEAK_SEPARATION_DEG for u in out):
            out.append(t)
        if len(out) == PEAKS:
            break
    return out


def _vertex(left: float, mid: float, right: float) -> float:
    """The offset (bins, within ±0.5) of the parabola's vertex through three samples."""
    den = left - 2.0 * mid + right
    return 0.0 if den >= 0 else float(np.clip(0.5 * (left - right) / den, -0.5, 0.5))
