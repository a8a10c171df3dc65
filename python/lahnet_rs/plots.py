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


def _save(plt: Any, fig: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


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
    verdict: str = "",
    max_points: int = 30_000,
    views: tuple[tuple[int, int, str], ...] = ((0, 1, "top (x-y)"), (0, 2, "side (x-z)")),
) -> Path:
    """Source (orange) and target (blue) before and after ``transform`` in two projections
    (``(axis, axis, label)``; default top x-y and side x-z), as a PNG with a legend and,
    below the title, ``verdict`` (e.g. the registration's reliability and numbers)."""
    plt = _pyplot()
    src = _thin(np.asarray(source, np.float64), max_points, 1)
    tgt = _thin(np.asarray(target, np.float64), max_points, 2)
    t = np.asarray(transform, np.float64)
    moved = src @ t[:3, :3].T + t[:3, 3]
    fig, axes = plt.subplots(len(views), 2, figsize=(10, 4.5 * len(views)), squeeze=False)
    for col, (s, label) in enumerate(((src, "before"), (moved, "after"))):
        for row, (a, b, view) in enumerate(views):
            ax = axes[row, col]
            ax.scatter(
                tgt[:, a], tgt[:, b], s=0.2, c="tab:blue", alpha=0.5, linewidths=0, label="target"
            )
            ax.scatter(
                s[:, a], s[:, b], s=0.2, c="tab:orange", alpha=0.5, linewidths=0, label="source"
            )
            ax.legend(loc="upper right", markerscale=20, fontsize=8)
            ax.set_aspect("equal")
            ax.set_title(f"{label}, {view}")
            ax.set_xticks([])
            ax.set_yticks([])
    if title or verdict:
        fig.suptitle("\n".join(x for x in (title, verdict) if x))
    fig.tight_layout()
    return _save(plt, fig, path)


def threshold_figure(curves: dict[str, Any], path: str | Path, *, label: str = "") -> Path:
    """FMR vs tau1 and vs tau2 (the paper's threshold figure) from
    :func:`lahnet_rs.evaluate.threshold_curves`."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(curves["tau1"], 100 * np.asarray(curves["fmr_vs_tau1"]), marker="o", label=label)
    a.set_xlabel("inlier distance tau1 (m)")
    a.set_ylabel("FMR (%)")
    b.plot(curves["tau2"], 100 * np.asarray(curves["fmr_vs_tau2"]), marker="o", label=label)
    b.set_xlabel("inlier ratio threshold tau2")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 100)
    if label:
        a.legend()
    fig.tight_layout()
    return _save(plt, fig, path)


def recall_vs_points(summary: dict[str, Any], path: str | Path, *, metric: str = "rr") -> Path:
    """Registration recall (or another summary metric) vs number of sampled points."""
    plt = _pyplot()
    pts = sorted(int(n) for n in summary["by_points"])
    vals = [100 * summary["by_points"][str(n)]["mean_std"][metric][0] for n in pts]
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(pts, vals, marker="o")
    ax.set_xscale("log")
    ax.set_xlabel("sampled points")
    ax.set_ylabel(f"{metric.upper()} (%)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(plt, fig, path)
