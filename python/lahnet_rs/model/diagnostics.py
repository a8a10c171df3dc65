"""Why a descriptor collapses or a transformer does nothing: statistics of validation passes.

:class:`Probe` hooks a model's Group and Interaction Transformers for the forward passes run
inside it and accumulates, per block: ``update`` = ‖Δ‖/‖x‖ of the block's change to the
features of its windows (0 = the branch does nothing), ``entropy`` = attention entropy over
log(number of keys) (1 = uniform attention, a cloud-wide mean; near 0 = one key); for the
Interaction Transformer also the partners: ``top_share`` (share of a cloud's windows taking
its most common partner: hubs), ``distinct`` (distinct partners / windows) and ``acc``
(share of source windows whose partner is the target window holding most of their voxels'
ground-truth neighbours; needs :meth:`Probe.set_truth`). :func:`feature_stats` gives the
effective rank and the mean cosine of random pairs of a feature matrix; :func:`window_stats`
windows per cloud and their diameter in metres for every window spec of a plan.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from .attention import InteractionTransformer
from .plan import BatchPlan, GeometryPlan


def block_names(model: Any) -> list[str]:
    """``gt0, gt1, ...`` and ``it`` for the transformers the model has."""
    names = [f"gt{i}" for i in range(len(model.gt))]
    return names + (["it"] if model.it is not None else [])


def diagnostic_columns(model: Any) -> list[str]:
    """The metrics.csv columns :func:`validation_diagnostics` fills for this model."""
    cols = ["val_erank", "val_cos"]
    for lv, size in model.config.window_specs:
        cols += [f"val_win{lv}_{size}_n", f"val_win{lv}_{size}_diam"]
    for name in block_names(model):
        cols += [f"val_{name}_update", f"val_{name}_entropy"]
        if name == "it":
            cols += ["val_it_top_share", "val_it_distinct", "val_it_acc"]
    return cols


def feature_stats(f: np.ndarray, seed: int = 0, pairs: int = 4000) -> dict[str, float]:
    """``erank``: exp of the entropy of the normalised singular values (1 = all features on
    one line, d = spread over all d dimensions); ``cos``: mean cosine of random row pairs
    (near 1 = collapsed onto one direction)."""
    f = np.asarray(f, dtype=np.float64)
    s = np.linalg.svd(f, compute_uv=False)  # uncentred: a shared direction is collapse
    p = s / max(s.sum(), 1e-12)
    p = p[p > 0]
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, len(f), (2, pairs))
    n = np.linalg.norm(f, axis=1).clip(min=1e-12)
    cos = (f[i] * f[j]).sum(1) / (n[i] * n[j])
    return {"erank": float(np.exp(-(p * np.log(p)).sum())), "cos": float(cos.mean())}


def window_stats(plan: GeometryPlan, voxel_size: float) -> dict[str, float]:
    """Per window spec ``(level, size)``: windows in the cloud and their mean diameter (m,
    the diagonal of each window's bounding box)."""
    out = {}
    for (lv, size), index in plan.windows.items():
        pts = plan.coords[lv].astype(np.float64) * voxel_size * 2**lv
        diam = []
        for row in index:
            row = row[row >= 0]
            if len(row):
                box = pts[row].max(0) - pts[row].min(0)
                diam.append(float(np.linalg.norm(box)))
        out[f"win{lv}_{size}_n"] = float(len(index))
        out[f"win{lv}_{size}_diam"] = float(np.mean(diam)) if diam else math.nan
    return out


class Probe:
    """Hooks for the forward passes run inside ``with Probe(model) as probe:``; then
    :meth:`summary` averages what they recorded. Recording recomputes attention weights
    explicitly, so it is for validation, not training."""

    def __init__(self, model: Any, partner_rules: Sequence[str] = ()) -> None:
        """``partner_rules``: also score these IT partner rules on the same features (keys
        ``it_<rule>_top_share`` etc.), beside the model's own (keys ``it_top_share``...)."""
        self.model = model
        self.rules = tuple(partner_rules)
        self.values: dict[str, list[float]] = defaultdict(list)
        self._handles: list[Any] = []
        self._truth: tuple[np.ndarray, float] | None = None

    def set_truth(self, transform: np.ndarray, voxel_size: float) -> None:
        """The ground truth of the next pair (source -> target), for the partner accuracy."""
        self._truth = (np.asarray(transform, np.float64), float(voxel_size))

    def __enter__(self) -> Probe:
        names = block_names(self.model)
        blocks = [*self.model.gt, *([self.model.it] if self.model.it is not None else [])]
        for name, block in zip(names, blocks, strict=True):
            self._handles.append(block.register_forward_hook(self._block_hook(name)))
            block.attn.record = self.values[f"{name}_entropy"]
        return self

    def __exit__(self, *exc: object) -> None:
        for h in self._handles:
            h.remove()
        self._handles.clear()
        for block in [*self.model.gt, *([self.model.it] if self.model.it is not None else [])]:
            block.attn.record = None

    def _block_hook(self, name: str) -> Any:
        def hook(block: torch.nn.Module, args: tuple[Any, ...], out: torch.Tensor) -> None:
            x, plan = args[0], args[1]
            mask = plan.windows[block.key].mask
            rows = plan.windows[block.key].index[mask]
            delta = (out[rows] - x[rows]).float().norm()
            self.values[f"{name}_update"].append(
                float(delta / x[rows].float().norm().clamp(min=1e-12))
            )
            if isinstance(block, InteractionTransformer):
                self._partners(block, x, plan, args[2])

        return hook

    def _partners(
        self, it: InteractionTransformer, x: torch.Tensor, plan: BatchPlan, pairs: Sequence[Any]
    ) -> None:
        from .attention import gather_windows

        windows = plan.windows[it.key]
        xw = gather_windows(x, windows)
        g = xw.masked_fill(~windows.mask.unsqueeze(-1), float("-inf")).amax(dim=1)
        p = windows.ptr
        for rule, tag in [(it.partner, "it")] + [(r, f"it_{r}") for r in self.rules]:
            partner = it.partners(g, windows, pairs, rule).cpu().numpy()
            for a, b in pairs:
                for c in (a, b):
                    own = partner[p[c] : p[c + 1]]
                    if len(own):
                        counts = np.unique(own, return_counts=True)[1]
                        self.values[f"{tag}_top_share"].append(float(counts.max() / len(own)))
                        self.values[f"{tag}_distinct"].append(float(len(counts) / len(own)))
                if self._truth is not None:
                    acc = self._accuracy(plan, it, partner, a, b)
                    self.values[f"{tag}_acc"].append(acc)

    def _accuracy(
        self, plan: BatchPlan, it: InteractionTransformer, partner: np.ndarray, a: int, b: int
    ) -> float:
        """Share of cloud ``a``'s windows (with ground-truth overlap) whose partner is the
        window of ``b`` holding most of their voxels' ground-truth nearest neighbours."""
        from ..correspond import knn

        assert self._truth is not None
        t, voxel = self._truth
        lv = it.level
        scale = voxel * 2**lv
        windows = plan.windows[it.key]
        idx, mask = windows.index.cpu().numpy(), windows.mask.cpu().numpy()
        wp = windows.ptr
        vp = plan.ptr[lv]
        coords = plan.coords[lv].cpu().numpy().astype(np.float64) * scale
        src, tgt = coords[vp[a] : vp[a + 1]], coords[vp[b] : vp[b + 1]]
        # voxel -> window (global window index) for the target cloud
        win_of = np.full(vp[-1], -1, np.int64)
        for w in range(wp[b], wp[b + 1]):
            win_of[idx[w][mask[w]]] = w
        moved = (src @ t[:3, :3].T + t[:3, 3]).astype(np.float32)
        d, j = knn(tgt.astype(np.float32), moved, k=1)
        near = np.where(d[:, 0] < 1.5 * scale, win_of[j[:, 0] + vp[b]], -1)
        hits, total = 0, 0
        for w in range(wp[a], wp[a + 1]):
            rows = idx[w][mask[w]] - vp[a]
            cand = near[rows]
            cand = cand[cand >= 0]
            if len(cand) == 0:
                continue
            vals, counts = np.unique(cand, return_counts=True)
            total += 1
            hits += int(partner[w] == vals[counts.argmax()])
        return hits / total if total else math.nan

    def summary(self) -> dict[str, float]:
        return {k: float(np.nanmean(v)) if v else math.nan for k, v in self.values.items()}
