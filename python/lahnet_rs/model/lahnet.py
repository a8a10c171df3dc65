"""LAHNet: FCGF's sparse-conv U-Net + Group Transformers in the encoder + an Interaction
Transformer at the bottleneck (paper §4; DESIGN.md §4.2). Both switches off = FCGF."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .._validate import as_device, integer, known_keys
from ..geometry import DEFAULT_SCHEME, MAX_BINS, MAX_ROUNDS, SCHEMES, voxelize
from .attention import ATTENTION_LOGITS, PARTNER_RULES, GroupTransformer, InteractionTransformer
from .backbone import ResUNet
from .plan import BatchPlan, GeometryPlan, collate_plans, geometry_plan

FORMAT = "lahnet-model/1"

# Limits of every integer config value: generous for real networks, small enough that no
# value can make a layer, a window or an attention matrix too large to allocate.
_LIMITS: dict[str, tuple[int, int]] = {
    "in_channels": (1, 64),
    "out_channels": (1, 1024),
    "channels": (1, 4096),
    "tr_channels": (1, 4096),
    "conv1_kernel": (1, 15),
    "gt_levels": (0, 3),
    "gt_windows": (1, 4096),
    "gt_heads": (1, 64),
    "gt_head_dims": (1, 1024),
    "cwn": (0, 64),
    "it_window": (1, 4096),
    "it_heads": (1, 64),
    "it_head_dim": (1, 1024),
    "ffn_ratio": (1, 16),
    "bins": (2, MAX_BINS),
    "rounds": (1, MAX_ROUNDS),
    "seed": (0, (1 << 64) - 1),
}
_TUPLES = ("channels", "tr_channels", "gt_levels", "gt_windows", "gt_heads", "gt_head_dims")
_INTS = tuple(k for k in _LIMITS if k not in _TUPLES)
_BOOLS = (
    "normalize",
    "group_transformer",
    "interaction_transformer",
    "positional_encoding",
    "zero_init_residual",
)


def _int_in(name: str, v: Any) -> int:
    lo, hi = _LIMITS[name]
    return integer(v, f"LAHNet config {name}", minimum=lo, maximum=hi)


@dataclass
class LAHNetConfig:
    """The network's hyper-parameters; defaults are the paper's (FCGF backbone, indoors)."""

    in_channels: int = 1
    out_channels: int = 32
    channels: tuple[int, int, int, int] = (32, 64, 128, 256)
    tr_channels: tuple[int, int, int, int] = (64, 64, 64, 128)
    conv1_kernel: int = 7
    bn_momentum: float = 0.05
    normalize: bool = True
    group_transformer: bool = True
    interaction_transformer: bool = True
    #: Group Transformers: levels (strides 2 and 8: the 64- and 256-channel stages), window
    #: sizes, heads and head widths (paper: M = [128, 64], heads [2, 4] x [32, 64]).
    gt_levels: tuple[int, ...] = (1, 3)
    gt_windows: tuple[int, ...] = (128, 64)
    gt_heads: tuple[int, ...] = (2, 4)
    gt_head_dims: tuple[int, ...] = (32, 64)
    cwn: int = 2
    it_window: int = 32
    #: How IT windows find their partner (``attention.PARTNER_RULES``; "argmax" = the
    #: paper's eq. 5).
    it_partner: str = "argmax"
    #: Attention logits of both transformers (``attention.ATTENTION_LOGITS``; "dot" = the
    #: paper's scaled dot product).
    attention: str = "dot"
    it_heads: int = 4
    it_head_dim: int = 128
    ffn_ratio: int = 2
    positional_encoding: bool = True
    #: Zero the last layer of every transformer residual branch (attention output, FFN out):
    #: the network starts as exactly its FCGF backbone and phases attention in. With random
    #: branches, window averaging at initialisation pulled the features of whole windows
    #: together and training stalled in the collapsed "hub" phase (docs/training.md).
    zero_init_residual: bool = True
    scheme: str = DEFAULT_SCHEME
    bins: int = 64
    rounds: int = 4
    seed: int = 0
    #: The voxel size (m) the weights were trained at; ``register``/``evaluate`` default to
    #: it (None: untrained, 2.5 cm indoors).
    voxel_size: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # A model file is input: every value is checked against limits before any layer or
        # window is allocated from it (a huge window size would abort the process).
        for name in _TUPLES:
            v = getattr(self, name)
            if not isinstance(v, (tuple, list)):
                raise TypeError(f"LAHNet config {name} must be a list, got {type(v).__name__}")
            setattr(self, name, tuple(_int_in(name, x) for x in v))
        for name in _INTS:
            setattr(self, name, _int_in(name, getattr(self, name)))
        for name in _BOOLS:
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"LAHNet config {name} must be true or false")
        for name in ("channels", "tr_channels"):
            if len(getattr(self, name)) != 4:
                raise ValueError(f"LAHNet config {name} must hold 4 values (one per level)")
        n = len(self.gt_levels)
        if not (len(self.gt_windows) == len(self.gt_heads) == len(self.gt_head_dims) == n):
            raise ValueError("gt_levels, gt_windows, gt_heads, gt_head_dims must match in length")
        if self.bins % 2:
            raise ValueError(f"LAHNet config bins must be even, got {self.bins}")
        if self.it_partner not in PARTNER_RULES:
            raise ValueError(
                f"LAHNet config it_partner must be one of {PARTNER_RULES}, got {self.it_partner!r}"
            )
        if self.attention not in ATTENTION_LOGITS:
            raise ValueError(
                f"LAHNet config attention must be one of {ATTENTION_LOGITS}, got {self.attention!r}"
            )
        if self.scheme not in SCHEMES:
            raise ValueError(f"LAHNet config scheme must be one of {SCHEMES}, got {self.scheme!r}")
        m = self.bn_momentum
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0 <= m <= 1:
            raise ValueError(f"LAHNet config bn_momentum must be in [0, 1], got {m!r}")
        v = self.voxel_size
        if v is not None and (
            isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1e3
        ):
            raise ValueError(f"LAHNet config voxel_size must be a positive size in m, got {v!r}")
        if not isinstance(self.extra, dict):
            raise TypeError("LAHNet config extra must be a mapping")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LAHNetConfig:
        known_keys(cls, d, "LAHNet config")
        return cls(**d)

    @property
    def window_specs(self) -> list[tuple[int, int]]:
        specs = []
        if self.group_transformer:
            specs += list(zip(self.gt_levels, self.gt_windows, strict=True))
        if self.interaction_transformer:
            specs.append((3, self.it_window))
        return list(dict.fromkeys(specs))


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
        c = self.config
        return geometry_plan(
            coords,
            levels=4,
            conv1_kernel=c.conv1_kernel,
            windows=c.window_specs,
            scheme=c.scheme,
            bins=c.bins,
            rounds=c.rounds,
            seed=c.seed,
        )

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


def _base(path: str | Path) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".safetensors", ".json") else p


def load_model(path: str | Path, *, device: torch.device | str | None = None) -> LAHNet:
    """Loads a model saved by :meth:`LAHNet.save` (safetensors + JSON, no pickle), in
    eval mode."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    base = _base(path)
    cfg_path, w_path = base.with_suffix(".json"), base.with_suffix(".safetensors")
    for p in (cfg_path, w_path):
        if not p.is_file():
            raise ValueError(f"model file not found: {p}")
    try:
        meta = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, RecursionError, UnicodeDecodeError) as e:
        raise ValueError(f"{cfg_path} is not valid JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{cfg_path} is not a lahnet model config (format {FORMAT!r})")
    if not isinstance(meta.get("config"), dict):
        raise ValueError(f"{cfg_path} has no config mapping")
    try:
        model = LAHNet(LAHNetConfig.from_dict(meta["config"]))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{cfg_path}: {e}") from None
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


@torch.inference_mode()
def extract_features(
    model: LAHNet,
    source: Any,
    target: Any,
    *,
    voxel_size: float = 0.025,
    device: torch.device | str | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Voxelises both clouds, builds their plans and runs the model under
    ``torch.inference_mode``, batch norm folded into the convolutions (:mod:`.fold`).

    Returns ``(src_voxels, src_feats, tgt_voxels, tgt_feats)`` as numpy: the kept points
    (K, 3) float32 (first point of each voxel) and their (K, 32) float32 features.
    """
    from .._validate import as_points

    if device is not None:
        model = model.to(as_device(device))
    pts = []
    plans = []
    for cloud in (source, target):
        p = as_points(cloud)
        coords, index = voxelize(p, voxel_size)
        pts.append(p[index])
        plans.append(model.plan(coords))
    from .fold import inference_model, inference_threads

    with inference_threads(model):
        fp, fq = inference_model(model)(plans[0], plans[1])
    return pts[0], fp.float().cpu().numpy(), pts[1], fq.float().cpu().numpy()
