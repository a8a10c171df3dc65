"""Headless matplotlib figures (``pip install lahnet-rs[plots]``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise ValueError("plots need matplotlib: pip install matplotlib") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _thin(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def registration_overlay(
    source: Any,
    target: Any,
    transform: Any,
    path: str | Path,
    *,
    title: str = "",
    max_points: int = 30_000,
    views: tuple[tuple[int, int, str], ...] = ((0, 1, "top (x-y)"), (0, 2, "side (x-z)")),
) -> Path:
    """Source (orange) and target (blue) before and after ``transform`` in two projections
    (``(axis, axis, label)``; default top x-y and side x-z), as a PNG."""
    plt = _pyplot()
    src = _thin(np.asarray(source, np.float64), max_points, 1)
    tgt = _thin(np.asarray(target, np.float64), max_points, 2)
    t = np.asarray(transform, np.float64)
    moved = src @ t[:3, :3].T + t[:3, 3]
    fig, axes = plt.subplots(len(views), 2, figsize=(10, 4.5 * len(views)), squeeze=False)
    for col, (s, label) in enumerate(((src, "before"), (moved, "after"))):
        for row, (a, b, view) in enumerate(views):
            ax = axes[row, col]
            ax.scatter(tgt[:, a], tgt[:, b], s=0.2, c="tab:blue", alpha=0.5, linewidths=0)
            ax.scatter(s[:, a], s[:, b], s=0.2, c="tab:orange", alpha=0.5, linewidths=0)
            ax.set_aspect("equal")
            ax.set_title(f"{label}, {view}")
            ax.set_xticks([])
            ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
