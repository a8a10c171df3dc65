"""Training settings: the :class:`TrainConfig` of ``lahnet train``, its file loader and its
command-line flags. Kept free of torch so that ``lahnet --help`` and config checks are
instant (the trainer itself is :mod:`lahnet_rs.train`)."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._validate import integer, known_keys
from .data.devsplit import split_fragments


@dataclass
class TrainConfig:
    data: list[str] = field(default_factory=list)
    data_format: str = "benchmark"  # benchmark (3DMatch layout) | fcgf | kitti
    kitti_train: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    benchmark: str = "3DMatch"  # gt folder of validation (and of training, by default)
    train_benchmarks: list[str] = field(default_factory=list)  # gt folders to train on
    benchmarks_dir: str | None = None  # gt folders, when not inside the data folders
    split: str | None = None  # dev-train: only dev-scene pairs / scans of fragments 0-29
    init_weights: str | None = None  # start from a saved model (fine-tuning)
    val: str | None = None
    val_split: str | None = None  # dev-val: validate on the dev scene's fragments 30-59
    val_pairs: int = 50
    select: str = "fmr"  # best epoch by: fmr (then IR) | rr (validation RR, then FMR, IR)
    self_supervised: list[str] = field(default_factory=list)
    self_supervised_overlap: tuple[float, float] = (0.3, 0.7)
    out: str = "runs/lahnet"
    epochs: int = 100
    batch_size: int = 4
    optimizer: str = "sgd"  # sgd (FCGF's recipe) | adam | adamw (momentum = beta1)
    lr: float = 0.1
    momentum: float = 0.8
    weight_decay: float = 1e-4
    gamma: float = 0.99
    # Attention-specific optimisation (defaults keep FCGF's recipe): the transformer blocks'
    # learning rate as a multiple of lr (PTv3 trains its attention at 0.1x, GeoTransformer-
    # style pipelines at 1e-4 overall), a linear warm-up over the first steps, and gradient
    # clipping by global norm (RegTR 0.1, CAST 0.5, Swin 5.0); 0 switches either off.
    transformer_lr_scale: float = 1.0
    warmup_steps: int = 0
    grad_clip: float = 0.0
    voxel_size: float = 0.025
    rotation_deg: float = 180.0
    # free: FCGF's, each cloud rotated on its own (a real pair keeps its relative rotation);
    # aligned: the source is first turned by the ground-truth rotation, so the rotations
    # are the only relative ones; validation turns its sources the same way. This is what
    # the rotation search with re-orientation hands the descriptor at test time.
    pair_orientation: str = "free"
    positive_radius: float = 1.5
    num_pos: int = 1024
    num_neg: int = 256
    pos_margin: float = 0.1
    neg_margin: float = 1.4
    safe_radius: float = 0.0  # m; > 0 drops negative candidates this close (loss.py)
    val_points: int = 5000
    tau1: float = 0.1
    tau2: float = 0.05
    workers: int = 0
    seed: int = 0
    amp: str = "none"  # none | bf16 | fp16 (autocast)
    device: str | None = None
    checkpoint_every: int = 0  # steps; 0 = at the end of every epoch only
    max_steps_per_epoch: int = 0  # 0 = the whole epoch
    progress: bool = True
    model: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known_keys(cls, d, "training config")
        cfg = cls(**d)
        for name in ("data", "self_supervised", "train_benchmarks"):
            v = getattr(cfg, name)
            setattr(cfg, name, [v] if isinstance(v, str) else list(v))
        cfg.self_supervised_overlap = tuple(cfg.self_supervised_overlap)  # type: ignore[assignment]
        if cfg.amp not in ("none", "bf16", "fp16"):
            raise ValueError(f"amp must be none, bf16 or fp16, got {cfg.amp!r}")
        if cfg.optimizer not in ("sgd", "adam", "adamw"):
            raise ValueError(f"optimizer must be sgd, adam or adamw, got {cfg.optimizer!r}")
        if cfg.select not in ("fmr", "rr"):
            raise ValueError(f"select must be fmr or rr, got {cfg.select!r}")
        if cfg.pair_orientation not in ("free", "aligned"):
            raise ValueError(
                f"pair_orientation must be free or aligned, got {cfg.pair_orientation!r}"
            )
        if cfg.split is not None:
            split_fragments(cfg.split)
        if cfg.val_split is not None:
            split_fragments(cfg.val_split)
        if cfg.data_format not in ("benchmark", "fcgf", "kitti"):
            raise ValueError(
                f"data_format must be benchmark, fcgf or kitti, got {cfg.data_format!r}"
            )
        _check_ranges(cfg)
        return cfg


# Bounds of the numeric settings: a NaN learning rate used to train to NaN weights and
# export them with exit status 0; a zero batch size failed deep inside the loader.
_INT_RANGES: dict[str, tuple[int, int]] = {
    "epochs": (1, 1_000_000),
    "batch_size": (1, 4096),
    "val_pairs": (1, 1_000_000),
    "num_pos": (1, 1_000_000),
    "num_neg": (1, 100_000),
    "val_points": (1, 10_000_000),
    "workers": (0, 256),
    "seed": (0, 2**63 - 1),
    "checkpoint_every": (0, 10**9),
    "max_steps_per_epoch": (0, 10**9),
    "warmup_steps": (0, 10**9),
}
_FLOAT_RANGES: dict[str, tuple[float, float, bool]] = {  # (lo, hi, lo allowed)
    "lr": (0.0, 10.0, False),
    "momentum": (0.0, 1.0, True),
    "weight_decay": (0.0, 1.0, True),
    "gamma": (0.0, 1.0, False),
    "voxel_size": (0.0, 100.0, False),
    "rotation_deg": (0.0, 180.0, True),
    "positive_radius": (0.0, 100.0, False),
    "pos_margin": (0.0, 10.0, True),
    "neg_margin": (0.0, 10.0, False),
    "safe_radius": (0.0, 100.0, True),
    "tau1": (0.0, 100.0, False),
    "tau2": (0.0, 1.0, True),
    "transformer_lr_scale": (0.0, 1000.0, False),
    "grad_clip": (0.0, 1e9, True),
}


def _check_ranges(cfg: TrainConfig) -> None:
    for name, (lo, hi) in _INT_RANGES.items():
        integer(getattr(cfg, name), f"training config {name}", minimum=lo, maximum=hi)
    for name, (flo, fhi, closed) in _FLOAT_RANGES.items():
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(f"training config {name} must be a number, got {v!r}")
        if not (math.isfinite(v) and (flo <= v if closed else flo < v) and v <= fhi):
            side = "[" if closed else "("
            raise ValueError(f"training config {name} must be in {side}{flo}, {fhi}], got {v}")
    lo, hi = cfg.self_supervised_overlap
    if not 0 < lo <= hi < 1:
        raise ValueError(
            f"training config self_supervised_overlap must satisfy 0 < lo <= hi < 1, "
            f"got {cfg.self_supervised_overlap}"
        )
    if not isinstance(cfg.progress, bool):
        raise TypeError("training config progress must be true or false")
    if not isinstance(cfg.model, dict):
        raise TypeError("training config model must be a mapping")
    if cfg.model:
        from .model import LAHNetConfig  # imports torch: only for a custom architecture

        LAHNetConfig.from_dict({"seed": 0, **cfg.model})  # the architecture, checked early


CONFIGS = Path(__file__).resolve().parent / "configs"


def config_names() -> list[str]:
    """The configs shipped in the package (``lahnet train --config NAME``)."""
    return sorted(p.stem for p in CONFIGS.glob("*.yaml"))


def find_config(name: str | Path) -> Path:
    """A config file: an existing path, else a shipped config by name (``dev-finetune``,
    ``configs/dev-finetune.yaml`` and ``dev-finetune.yaml`` all name the same one)."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = CONFIGS / f"{path.stem}.yaml"
    if shipped.is_file():
        return shipped
    raise ValueError(f"no config file {name}; shipped configs: {', '.join(config_names())}")


def load_config(path: str | Path) -> dict[str, Any]:
    path = find_config(path)
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            d = yaml.safe_load(text)
        except RecursionError:
            raise ValueError(f"{path} is nested too deeply to be a config") from None
        except yaml.YAMLError as e:
            raise ValueError(f"{path} is not valid YAML: {e}") from None
    else:
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as e:
            raise ValueError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: a training config must be a mapping")
    return d


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML or JSON training config")
    p.add_argument("--data", action="append", help="training data folder (repeatable)")
    p.add_argument("--val", help="validation benchmark folder (3DMatch layout)")
    p.add_argument(
        "--self-supervised",
        action="append",
        dest="self_supervised",
        help="folder of unlabelled scans to make crop pairs from (repeatable)",
    )
    p.add_argument(
        "--split", help="dev-train: use only the dev scene's fragments 0-29 of --data / scans"
    )
    p.add_argument("--val-split", dest="val_split", help="dev-val: validate on fragments 30-59")
    p.add_argument(
        "--benchmarks-dir", dest="benchmarks_dir", help="gt folders (3DMatch/, 3DLoMatch/)"
    )
    p.add_argument("--init-weights", dest="init_weights", help="fine-tune from a saved model")
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int, dest="batch_size")
    p.add_argument("--workers", type=int)
    p.add_argument("--out", help="output folder (checkpoints, metrics.csv, model.*)")
    p.add_argument("--amp", choices=("none", "bf16", "fp16"))
    p.add_argument("--device")
    p.add_argument("--seed", type=int)
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--overwrite", action="store_true", help="replace an earlier run in OUT (else refused)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key (JSON value), e.g. --set lr=0.05",
    )


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    d: dict[str, Any] = load_config(args.config) if args.config else {}
    for key in (
        "data",
        "val",
        "split",
        "val_split",
        "benchmarks_dir",
        "init_weights",
        "self_supervised",
        "epochs",
        "batch_size",
        "workers",
        "out",
        "amp",
        "device",
        "seed",
    ):
        v = getattr(args, key, None)
        if v is not None:
            d[key] = v
    if getattr(args, "no_progress", False):
        d["progress"] = False
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            d[key] = json.loads(value)
        except (json.JSONDecodeError, RecursionError):
            d[key] = value
    return TrainConfig.from_dict(d)
