"""The network's configuration and its file format (the JSON beside the safetensors),
without torch: the CPU inference engine (:mod:`.engine`) reads them too."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._validate import integer, known_keys
from ..geometry import DEFAULT_SCHEME, MAX_BINS, MAX_ROUNDS, SCHEMES

#: Attention logits: ``dot`` = ``q kᵀ / sqrt(d)`` (the paper's); ``cosine`` = cosine of q
#: and k times a learned per-head scale (Swin Transformer V2's scaled cosine attention):
#: the logits start at a useful magnitude instead of near zero, so attention can leave
#: uniform before the zero-initialised output projection has grown.
ATTENTION_LOGITS = ("dot", "cosine")
#: How the Interaction Transformer pairs windows: ``argmax`` of ``G_p G_q^T`` (the paper's
#: eq. 5; max-pooled post-ReLU features, so large-norm windows win every row: hubs),
#: ``cosine`` (rows normalised first), ``dual_softmax`` (cosine scores through a softmax
#: over rows times one over columns, temperature 0.1: a window popular with every row
#: scores low, as in GeoTransformer's and LoFTR's matching).
PARTNER_RULES = ("argmax", "cosine", "dual_softmax")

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
    #: How IT windows find their partner (``PARTNER_RULES``; "argmax" = the
    #: paper's eq. 5).
    it_partner: str = "argmax"
    #: Attention logits of both transformers (``ATTENTION_LOGITS``; "dot" = the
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


def model_base(path: str | Path) -> Path:
    """The path of a saved model without its ``.safetensors`` / ``.json`` suffix."""
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".safetensors", ".json") else p


def read_config(path: str | Path) -> tuple[LAHNetConfig, Path]:
    """The config of a model saved by ``LAHNet.save`` and its weights file, both checked to
    exist (``ValueError`` with the reason otherwise)."""
    base = model_base(path)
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
        return LAHNetConfig.from_dict(meta["config"]), w_path
    except (TypeError, ValueError) as e:
        raise ValueError(f"{cfg_path}: {e}") from None
