"""LAHNet: FCGF's sparse-conv U-Net + Group Transformers in the encoder + an Interaction
Transformer at the bottleneck (paper §4; DESIGN.md §4.2). Both switches off = FCGF."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .._validate import as_device
from .attention import GroupTransformer, InteractionTransformer
from .backbone import ResUNet
from .config import FORMAT, LAHNetConfig, model_base, read_config
from .describe import extract_features
from .plan import BatchPlan, GeometryPlan, collate_plans, plan_for

# Re-exported: the config and its format lived here before config.py.
__all__ = ["FORMAT", "LAHNet", "LAHNetConfig", "extract_features", "load_model"]
_base = model_base


class LAHNet(nn.Module):
    """The descriptor network. ``model(source, target)`` takes two :class:`GeometryPlan`
    (or two equal-length lists of them, a batch of pairs) and returns ``(F_p, F_q)``: (N, 32)
    features aligned with the input voxels (lists for a batch)."""

    def __init__(self, config: LAHNetConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        cfg = config or LAHNetConfig()
        if overrides:
            cfg = LAHNetConfig.from_dict({**asdict(cfg), **overrides})
        self.config = cfg
        self.backbone = ResUNet(
            in_channels=cfg.in_channels,
            out_channels=cfg.out_channels,
            channels=cfg.channels,
            tr_channels=cfg.tr_channels,
            conv1_kernel=cfg.conv1_kernel,
            bn_momentum=cfg.bn_momentum,
            normalize=cfg.normalize,
        )
        self.gt = nn.ModuleList()
        if cfg.group_transformer:
            for lv, win, heads, hd in zip(
                cfg.gt_levels, cfg.gt_windows, cfg.gt_heads, cfg.gt_head_dims, strict=True
            ):
                self.gt.append(
                    GroupTransformer(
                        cfg.channels[lv],
                        heads,
                        hd,
                        level=lv,
                        window=win,
                        cwn=cfg.cwn,
                        ffn_ratio=cfg.ffn_ratio,
                        positional_encoding=cfg.positional_encoding,
                        logits=cfg.attention,
                    )
                )
        self.it = (
            InteractionTransformer(
                cfg.channels[3],
                cfg.it_heads,
                cfg.it_head_dim,
                level=3,
                window=cfg.it_window,
                ffn_ratio=cfg.ffn_ratio,
                partner=cfg.it_partner,
                logits=cfg.attention,
            )
            if cfg.interaction_transformer
            else None
        )
        if cfg.zero_init_residual:
            blocks = [*self.gt, *([self.it] if self.it is not None else [])]
            for block in blocks:
                for layer in (block.attn.out, block.ffn[-1]):
                    nn.init.zeros_(layer.weight)
                    nn.init.zeros_(layer.bias)

    # -- geometry -------------------------------------------------------------------------
    def plan(self, coords: Any) -> GeometryPlan:
        """The geometry plan this configuration needs, from unique voxel coordinates."""
        return plan_for(self.config, coords)

    @property
    def device(self) -> torch.device:
        return self.backbone.final.weight.device

    # -- forward --------------------------------------------------------------------------
    def _cross_window_seed(self) -> int | None:
        # Training draws cross windows from torch's global RNG (seeded and checkpointed by
        # the trainer); evaluation seeds each cloud's draw with the config seed: fixed choices.
        return None if self.training else self.config.seed

    def forward_batch(
        self,
        plan: BatchPlan,
        pairs: Sequence[tuple[int, int]] = (),
        seeds: Sequence[int] | None = None,
    ) -> torch.Tensor:
        """Features (N_0, out) of every voxel of a batched plan; ``pairs`` lists the
        (source, target) cloud indices the Interaction Transformer connects; ``seeds`` (one
        per cloud) fix the cross-window draws in training (the trainer derives them from its
        step, so runs split across processes draw what one process would)."""
        if self.it is not None and not pairs:
            raise ValueError("the Interaction Transformer needs pairs of clouds")
        if seeds is not None and len(seeds) != plan.num_clouds:
            raise ValueError(f"need one seed per cloud ({plan.num_clouds}), got {len(seeds)}")
        seed = self._cross_window_seed() if seeds is None else list(seeds)
        by_level: dict[int, list[GroupTransformer]] = {}
        for gt in self.gt:
            by_level.setdefault(gt.level, []).append(gt)

        def hook(level: int, x: torch.Tensor) -> torch.Tensor:
            for gt in by_level.get(level, []):
                x = gt(x, plan, seed)
            if level == 3 and self.it is not None:
                x = self.it(x, plan, pairs)
            return x

        return self.backbone(plan, hook)

    def forward(
        self,
        source: GeometryPlan | Sequence[GeometryPlan],
        target: GeometryPlan | Sequence[GeometryPlan],
        seeds: Sequence[int] | None = None,
    ) -> tuple[Any, Any]:
        """``seeds``: one per pair (training); cloud seeds are derived from them."""
        single = isinstance(source, GeometryPlan)
        src = [source] if single else list(source)
        tgt = [target] if isinstance(target, GeometryPlan) else list(target)
        if len(src) != len(tgt) or not src:
            raise ValueError(f"need as many sources as targets, got {len(src)} and {len(tgt)}")
        b = len(src)
        batch = collate_plans(src + tgt, self.device)
        cloud_seeds = None
        if seeds is not None:
            if len(seeds) != b:
                raise ValueError(f"need one seed per pair ({b}), got {len(seeds)}")
            cloud_seeds = [2 * int(s) for s in seeds] + [2 * int(s) + 1 for s in seeds]
        pairs = [(i, b + i) for i in range(b)]
        feats = batch.split(self.forward_batch(batch, pairs, cloud_seeds))
        fp, fq = feats[:b], feats[b:]
        return (fp[0], fq[0]) if single else (fp, fq)

    # -- persistence ----------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Writes ``<path>.safetensors`` and ``<path>.json`` (config); returns the weights path."""
        from safetensors.torch import save_file

        base = _base(path)
        base.parent.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(tensors, str(base.with_suffix(".safetensors")), metadata={"format": FORMAT})
        meta = {"format": FORMAT, "config": asdict(self.config)}
        base.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
        return base.with_suffix(".safetensors")


def load_model(path: str | Path, *, device: torch.device | str | None = None) -> LAHNet:
    """Loads a model saved by :meth:`LAHNet.save` (safetensors + JSON, no pickle), in
    eval mode."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    config, w_path = read_config(path)
    try:
        model = LAHNet(config)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{w_path.with_suffix('.json')}: {e}") from None
    try:
        state = load_file(str(w_path))
    except (SafetensorError, OSError) as e:
        raise ValueError(f"cannot read weights {w_path}: {e}") from None
    expected = model.state_dict()
    wrong = [
        f"{k} {tuple(v.shape)} (config: {tuple(expected[k].shape)})"
        for k, v in state.items()
        if k in expected and v.shape != expected[k].shape
    ]
    if wrong:
        raise ValueError(f"{w_path} does not match its config: tensor shapes {wrong[:3]}")
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(
            f"{w_path} does not match its config: missing {missing[:5]}, unexpected "
            f"{unexpected[:5]}"
        )
    return model.to(as_device(device)).eval()
