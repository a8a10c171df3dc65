"""Training (FCGF's recipe, reference/protocols.md §4): ``lahnet train --config FILE`` or, for
several processes, ``torchrun --nproc_per_node N -m lahnet_rs.train --config FILE``.

SGD (lr 0.1, momentum 0.8, weight decay 1e-4), ExponentialLR gamma 0.99 per epoch, batches
of pairs, each cloud rotated by up to ±180°, the hardest-contrastive loss per pair.
Validation FMR each epoch (5000 sampled points, tau1 0.1 m, tau2 5 %); the best epoch by FMR
is exported as ``OUT/model.safetensors`` + ``OUT/model.json``.

Reproducible and resumable: every random choice of a step (sample order, augmentation, loss
sampling, cross windows) comes from ``(seed, epoch, step)``, and checkpoints (written
atomically: write, then rename) hold weights, optimiser momentum, scheduler and progress,
so ``--resume`` continues bit for bit where a run stopped.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._progress import progress_bar
from ._validate import as_device
from .correspond import mutual_matches
from .data.collate import PairDataset, PairSample, collate_pairs
from .data.devsplit import DEV_SCENE, fragment_id, guard_training, split_fragments
from .data.selfsup import ScanCrop, scan_crops
from .data.threedmatch import ThreeDMatchBenchmark
from .data.training import TrainingPair, benchmark_pairs, fcgf_pairs
from .geometry import voxelize
from .loss import hardest_contrastive
from .model import LAHNet, LAHNetConfig
from .train_config import TrainConfig, add_arguments, config_from_args

CHECKPOINT = "checkpoint.safetensors"
BEST = "best.safetensors"


# -- distributed --------------------------------------------------------------------------


def _dist() -> tuple[int, int]:
    """(rank, world size), initialising torch.distributed under torchrun."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


# -- data ---------------------------------------------------------------------------------


def training_pairs(cfg: TrainConfig) -> list[TrainingPair | ScanCrop]:
    """Every training item; none may be a dev-val fragment (:func:`devsplit.guard_training`)."""
    pairs: list[TrainingPair | ScanCrop] = []
    keep = split_fragments(cfg.split) if cfg.split else None
    for d in cfg.data:
        if cfg.data_format == "fcgf":
            pairs += fcgf_pairs(d)
        elif cfg.data_format == "kitti":
            pairs += kitti_training_pairs(d, cfg.kitti_train)
        else:
            split = cfg.split if _holds_dev_scene(Path(d)) else None
            for name in cfg.train_benchmarks or [cfg.benchmark]:
                # a folder with its own ground truth (``lahnet synth`` output) uses it, so
                # real and synthetic folders mix in one run
                gt_dir = None if (Path(d) / name).is_dir() else cfg.benchmarks_dir
                bench = ThreeDMatchBenchmark(d, name, gt_dir, split=split)
                pairs += benchmark_pairs(bench)
    for d in cfg.self_supervised:
        crops = scan_crops(d, overlap=cfg.self_supervised_overlap)
        if keep is not None:
            crops = [c for c in crops if not _in_dev_scene(c.path) or fragment_id(c.path) in keep]
        pairs += crops
    if not pairs:
        raise ValueError("no training data: give --data DIR and/or --self-supervised DIR")
    guard_training(
        f for c in pairs for f in ([c.path] if isinstance(c, ScanCrop) else [c.source, c.target])
    )
    return pairs


def _holds_dev_scene(root: Path) -> bool:
    """The split filters the dev scene only: other scenes have no dev-val fragments."""
    return (root / DEV_SCENE).is_dir() or any(root.glob(f"*_{DEV_SCENE}"))


def _in_dev_scene(path: Path) -> bool:
    name = Path(path).parent.name
    return name == DEV_SCENE or name.endswith("_" + DEV_SCENE)


def kitti_training_pairs(root: str, sequences: Sequence[int]) -> list[TrainingPair]:
    """FCGF's KITTI pairs with ICP-refined ground truth (computed once, cached on disk)."""
    from .data.kitti import KITTIOdometry

    data = KITTIOdometry(root, sequences)
    out = []
    for seq, t0, t1 in data.pairs:
        name = f"{seq:02d}" if (Path(root) / "sequences" / f"{seq:02d}").is_dir() else str(seq)
        velo = Path(root) / "sequences" / name / "velodyne"
        out.append(
            TrainingPair(
                velo / f"{t0:06d}.bin",
                velo / f"{t1:06d}.bin",
                data.ground_truth(seq, t0, t1),
                None,
                name,
            )
        )
    return out


def _batches(n: int, cfg: TrainConfig, epoch: int, rank: int, world: int) -> list[list[int]]:
    """This rank's share of every batch of the epoch (each global batch split across ranks)."""
    order = np.random.default_rng([cfg.seed, epoch, 7]).permutation(n)
    size = cfg.batch_size
    out = []
    for b in range(n // size):
        chunk = order[b * size : (b + 1) * size]
        out.append([int(i) for i in chunk[rank::world]])
    return out


# -- checkpoints --------------------------------------------------------------------------


def _write_atomic(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    from safetensors.torch import save_file

    tmp = path.with_name(path.name + ".tmp")
    save_file(
        {k: v.detach().cpu().contiguous() for k, v in tensors.items()},
        str(tmp),
        metadata={"state": json.dumps(meta)},
    )
    os.replace(tmp, path)


def save_checkpoint(
    path: Path, model: LAHNet, opt: torch.optim.Optimizer, sched: Any, state: dict[str, Any]
) -> None:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    params = [p for g in opt.param_groups for p in g["params"]]
    for i, p in enumerate(params):
        for key, value in opt.state.get(p, {}).items():
            if isinstance(value, torch.Tensor):  # SGD momentum; Adam moments and step
                tensors[f"optim.{i}.{key}"] = value
    meta = {**state, "scheduler": sched.state_dict(), "model_config": asdict(model.config)}
    _write_atomic(path, tensors, meta)


def load_checkpoint(
    path: Path, model: LAHNet, opt: torch.optim.Optimizer, sched: Any
) -> dict[str, Any]:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads(f.metadata()["state"])
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # corrupt or foreign file
        raise ValueError(f"cannot read checkpoint {path}: {e}") from None
    dev = next(model.parameters()).device
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    params = [p for g in opt.param_groups for p in g["params"]]
    for i, p in enumerate(params):
        prefix = f"optim.{i}."
        for k, v in tensors.items():
            if k.startswith(prefix):
                key = k[len(prefix) :]
                opt.state[p][key] = v if key == "step" else v.to(dev)
    sched.load_state_dict(meta.pop("scheduler"))
    for g, lr in zip(opt.param_groups, sched.get_last_lr(), strict=True):
        g["lr"] = lr
    return meta


# -- validation ---------------------------------------------------------------------------


@torch.no_grad()
def validate(
    model: LAHNet, bench: ThreeDMatchBenchmark, cfg: TrainConfig, device: torch.device
) -> dict[str, float]:
    """Validation over the first ``val_pairs`` pairs: ``val_points`` random source voxels,
    their nearest target feature (non-mutual, as FCGF), inliers within tau1 under the ground
    truth; ``fmr`` = share of pairs with IR > tau2, ``ir`` the mean IR. ``mutual`` (sampled
    voxels whose match is mutual) exposes collapsed, "hub" features, which starve RANSAC of
    correspondences while IR still looks fine. ``rr``: RANSAC on the mutual matches of
    ``val_points`` voxels per cloud, registered when the gt.info RMSE <= 0.2 m, over pairs
    with j - i > 1 (the benchmark's recall; nan without gt.info). The rest are the
    diagnostics of :mod:`.model.diagnostics` (feature effective rank and random-pair cosine,
    windows per cloud and their diameter, per transformer ‖Δ‖/‖x‖ and attention entropy,
    Interaction Transformer partner statistics)."""
    from .metrics import rmse_3dmatch
    from .model.diagnostics import Probe, feature_stats, window_stats
    from .ransac import ransac

    was = model.training
    model.eval()
    irs, mutual, registered = [], [], []
    diag: dict[str, list[float]] = {}
    probe = Probe(model)
    try:
        for k in range(min(cfg.val_pairs, len(bench))):
            p = orig = bench[k]
            turn = np.eye(4)  # source frame -> the frame it is described in
            if cfg.pair_orientation == "aligned":
                p, turn = turned_source(p)
            plans, pts = [], []
            for cloud in (p.source, p.target):
                coords, idx = voxelize(cloud, cfg.voxel_size)
                plans.append(model.plan(coords))
                pts.append(cloud[idx])
            probe.set_truth(p.transform, cfg.voxel_size)
            with probe:
                fp, fq = model(plans[0], plans[1])
            fp, fq = fp.float().cpu().numpy(), fq.float().cpu().numpy()
            for stats in (
                feature_stats(fp, seed=k),
                *(window_stats(q, cfg.voxel_size) for q in plans),
            ):
                for key, val in stats.items():
                    diag.setdefault(key, []).append(val)
            rng = np.random.default_rng([cfg.seed, k])
            sel = rng.choice(len(fp), min(len(fp), cfg.val_points), replace=False)
            nn = mutual_matches(fp[sel], fq, mutual=False)
            src = pts[0][sel[nn[:, 0]]] @ p.transform[:3, :3].T + p.transform[:3, 3]
            d = np.linalg.norm(src - pts[1][nn[:, 1]], axis=1)
            irs.append(float((d < cfg.tau1).mean()))
            mutual.append(len(mutual_matches(fp[sel], fq, mutual=True)) / len(sel))
            if p.info is None or p.consecutive:
                continue
            tsel = rng.choice(len(fq), min(len(fq), cfg.val_points), replace=False)
            corr = mutual_matches(fp[sel], fq[tsel], mutual=True)
            ok = False
            if len(corr) >= 3:
                corr = np.stack([sel[corr[:, 0]], tsel[corr[:, 1]]], 1)
                est = ransac(pts[0], pts[1], corr, distance=2 * cfg.voxel_size, seed=k)
                # gt.info is in the source's own frame: the estimate goes back there
                ok = rmse_3dmatch(est.transform @ turn, orig.transform, p.info) <= 0.2
            registered.append(ok)
    finally:
        model.train(was)
    return {
        "fmr": float(np.mean(np.array(irs) > cfg.tau2)),
        "ir": float(np.mean(irs)),
        "mutual": float(np.mean(mutual)),
        "rr": float(np.mean(registered)) if registered else math.nan,
        **{key: float(np.mean(v)) for key, v in diag.items()},
        **probe.summary(),
    }


def turn_by_truth(
    source: np.ndarray, transform: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``source`` turned (about the origin) by the rotation of its ground truth
    ``transform``, so it shares the target's orientation; the transform of the turned
    source; the turn (4, 4)."""
    turn = np.eye(4)
    turn[:3, :3] = transform[:3, :3]
    src = (source.astype(np.float64) @ turn[:3, :3].T).astype(np.float32)
    return src, transform @ np.linalg.inv(turn), turn


def turned_source(p: Any) -> tuple[Any, np.ndarray]:
    """The pair with its source turned by :func:`turn_by_truth`, both clouds in one
    orientation as ``pair_orientation: aligned`` trains them, and the turn (4, 4)."""
    from dataclasses import replace

    src, transform, turn = turn_by_truth(p.source, p.transform)
    return replace(p, source=src, transform=transform), turn


def validation_fmr(
    model: LAHNet, bench: ThreeDMatchBenchmark, cfg: TrainConfig, device: torch.device
) -> tuple[float, float, float]:
    """(FMR, mean inlier ratio, mean mutual share) of :func:`validate`."""
    v = validate(model, bench, cfg, device)
    return v["fmr"], v["ir"], v["mutual"]


# -- training -----------------------------------------------------------------------------


def _aligned(s: PairSample) -> tuple[np.ndarray, np.ndarray]:
    """Both clouds of a sample in the target frame."""
    t = s.transform
    return s.source.astype(np.float64) @ t[:3, :3].T + t[:3, 3], s.target.astype(np.float64)


def warm_start(init: str, overrides: dict[str, Any]) -> LAHNet:
    """The saved model ``init``; with ``overrides`` (e.g. transformers switched on), its
    architecture changed by them and every saved tensor that still fits loaded: a warm
    start from FCGF weights leaves only the new transformer blocks at their (zero-init)
    start. Anything else that no longer fits is an error."""
    from .pipeline import resolve_model

    saved = resolve_model(init)
    if not overrides:
        return saved
    cfg = LAHNetConfig.from_dict({**asdict(saved.config), **overrides})
    model = LAHNet(cfg)
    own = model.state_dict()
    state = saved.state_dict()
    bad = [k for k, v in state.items() if k in own and own[k].shape != v.shape]
    gone = [k for k in state if k not in own and not k.startswith(("gt.", "it."))]
    if bad or gone:
        raise ValueError(
            f"init_weights {init} do not fit the overridden model: shapes differ for "
            f"{bad[:3]}, not in it: {gone[:3]} (only transformer blocks may be added or dropped)"
        )
    missing, _ = model.load_state_dict(state, strict=False)
    new = [k for k in missing if not k.startswith(("gt.", "it."))]
    if new:
        raise ValueError(f"init_weights {init} lack backbone tensors {new[:3]}")
    return model


TRANSFORMER_PREFIXES = ("gt.", "it.")  # the Group and Interaction Transformer blocks


def param_groups(model: torch.nn.Module, cfg: TrainConfig) -> list[dict[str, Any]]:
    """One group at ``lr``, or with ``transformer_lr_scale`` != 1 the backbone at ``lr`` and
    the transformer blocks at ``lr * transformer_lr_scale`` (in that order, which the
    checkpoint's optimiser state follows)."""
    named = list(model.named_parameters())
    tr = [p for n, p in named if n.startswith(TRANSFORMER_PREFIXES)]
    if cfg.transformer_lr_scale == 1.0 or not tr:
        return [{"params": [p for _, p in named], "lr": cfg.lr}]
    rest = [p for n, p in named if not n.startswith(TRANSFORMER_PREFIXES)]
    return [
        {"params": rest, "lr": cfg.lr},
        {"params": tr, "lr": cfg.lr * cfg.transformer_lr_scale},
    ]


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    params, lr, wd = param_groups(model, cfg), cfg.lr, cfg.weight_decay
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=cfg.momentum, weight_decay=wd)
    opt = torch.optim.Adam if cfg.optimizer == "adam" else torch.optim.AdamW
    return opt(params, lr=lr, betas=(cfg.momentum, 0.999), weight_decay=wd)


class Trainer:
    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.rank, self.world = _dist()
        if cfg.batch_size % self.world:
            raise ValueError(
                f"batch_size {cfg.batch_size} must be a multiple of the {self.world} processes"
            )
        if cfg.device:
            self.device = as_device(cfg.device)
        elif torch.cuda.is_available():
            self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        else:
            self.device = torch.device("cpu")
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._cols: list[str] | None = None  # metrics.csv columns, read on first log
        torch.manual_seed(cfg.seed)  # initial weights: the same on every rank
        mcfg = {"seed": cfg.seed, "voxel_size": cfg.voxel_size, **cfg.model}
        if cfg.init_weights:  # fine-tuning: the saved architecture, its weights
            self.model = warm_start(cfg.init_weights, cfg.model).to(self.device)
            self.model.config.voxel_size = cfg.voxel_size
        else:
            self.model = LAHNet(LAHNetConfig.from_dict(mcfg)).to(self.device)
        self.net: torch.nn.Module = self.model
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = DistributedDataParallel(self.model, device_ids=ids)
        self.opt = make_optimizer(self.model, cfg)
        self.sched = torch.optim.lr_scheduler.ExponentialLR(self.opt, gamma=cfg.gamma)
        self.dataset = PairDataset(
            training_pairs(cfg),
            self.model.plan,
            voxel_size=cfg.voxel_size,
            rotation=math.radians(cfg.rotation_deg),
            positive_radius=cfg.positive_radius,
            seed=cfg.seed,
            aligned=cfg.pair_orientation == "aligned",
        )
        if len(self.dataset) < cfg.batch_size:
            raise ValueError(
                f"{len(self.dataset)} training pairs cannot fill a batch of {cfg.batch_size}"
            )
        self.val = (
            ThreeDMatchBenchmark(cfg.val, cfg.benchmark, cfg.benchmarks_dir, split=cfg.val_split)
            if cfg.val
            else None
        )
        self.state: dict[str, Any] = {"epoch": 0, "step": 0, "best_fmr": -1.0, "history": []}
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=cfg.amp == "fp16")

    # one optimisation step over this rank's share of a batch
    def step(self, samples: list[PairSample], epoch: int, step: int) -> dict[str, float]:
        cfg = self.cfg
        # Pair k of this rank is pair rank + k * world of the global batch: seeding by that
        # index makes a distributed step draw exactly what one process would.
        index = [self.rank + k * self.world for k in range(len(samples))]
        seeds = [
            int(np.random.default_rng([cfg.seed, epoch, step, i, 1]).integers(2**31)) for i in index
        ]
        self.opt.zero_grad(set_to_none=True)
        dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(cfg.amp)
        with torch.autocast(self.device.type, dtype=dtype, enabled=dtype is not None):
            fp, fq = self.net(
                [s.source_plan for s in samples], [s.target_plan for s in samples], seeds
            )
        terms = []
        for k, s in enumerate(samples):
            rng = np.random.default_rng([cfg.seed, epoch, step, index[k]])
            terms.append(
                hardest_contrastive(
                    fp[k].float(),
                    fq[k].float(),
                    s.positives,
                    rng,
                    num_pos=cfg.num_pos,
                    num_neg=cfg.num_neg,
                    pos_margin=cfg.pos_margin,
                    neg_margin=cfg.neg_margin,
                    safe_radius=cfg.safe_radius,
                    points=_aligned(s) if cfg.safe_radius > 0 else None,
                )
            )
        loss = torch.stack([t.loss for t in terms]).mean()
        self.scaler.scale(loss).backward()
        if cfg.grad_clip > 0:
            self.scaler.unscale_(self.opt)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
        base = self.sched.get_last_lr()
        warm = self._warmup(epoch, step)
        for g, lr in zip(self.opt.param_groups, base, strict=True):
            g["lr"] = lr * warm
        self.scaler.step(self.opt)
        self.scaler.update()
        for g, lr in zip(self.opt.param_groups, base, strict=True):
            g["lr"] = lr  # the epoch scheduler multiplies the stored rate, not the warm one
        out = torch.stack(
            [
                loss.detach(),
                torch.stack([t.pos for t in terms]).mean().detach(),
                torch.stack([t.neg for t in terms]).mean().detach(),
            ]
        )
        if self.world > 1:
            import torch.distributed as dist

            dist.all_reduce(out)
            out /= self.world
        return {"loss": float(out[0]), "pos": float(out[1]), "neg": float(out[2])}

    def _loader(self, batches: list[list[int]]) -> Any:
        return torch.utils.data.DataLoader(
            self.dataset,
            batch_sampler=batches,
            num_workers=self.cfg.workers,
            collate_fn=collate_pairs,
            persistent_workers=False,
        )

    def _log(self, row: dict[str, Any]) -> None:
        if self.rank:
            return
        path = self.out / "metrics.csv"
        cols = self._columns(path)
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow({c: row.get(c, "") for c in cols})
        if self._tb is not None:
            for k, v in row.items():
                if k in ("loss", "pos", "neg", "lr") or k.startswith("val_"):
                    if isinstance(v, float) and not math.isnan(v):
                        self._tb.add_scalar(k, v, row["step"])

    def _columns(self, path: Path) -> list[str]:
        """The log's columns: an existing file's header (a resumed run keeps its layout),
        else the fixed ones plus this model's diagnostics. Read once per run."""
        if self._cols is None:
            self._cols = self._read_columns(path)
        return self._cols

    def _read_columns(self, path: Path) -> list[str]:
        if path.is_file():
            with open(path, newline="") as f:
                header = next(csv.reader(f), None)
            if header:
                return header
        from .model.diagnostics import diagnostic_columns

        fixed = [
            "epoch",
            "step",
            "loss",
            "pos",
            "neg",
            "lr",
            "pairs_per_s",
            "val_fmr",
            "val_ir",
            "val_mutual",
            "val_rr",
            "time",
        ]
        return fixed + diagnostic_columns(self.model)

    def _save(self, name: str) -> None:
        if self.rank == 0:
            save_checkpoint(self.out / name, self.model, self.opt, self.sched, self.state)

    def resume(self) -> bool:
        path = self.out / CHECKPOINT
        if not path.is_file():
            return False
        self.state = load_checkpoint(path, self.model, self.opt, self.sched)
        self.state.pop("model_config", None)
        self._trim_log()
        return True

    def _trim_log(self) -> None:
        """Drops log rows written after the checkpoint (they will be written again)."""
        path = self.out / "metrics.csv"
        if self.rank or not path.is_file():
            return
        resumed = self._global_step(self.state["epoch"], self.state["step"])
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            cols = reader.fieldnames or []
            rows = [
                r
                for r in reader
                if (r["loss"] == "" and int(r["epoch"]) <= self.state["epoch"])
                or (r["loss"] != "" and int(r["step"]) < resumed)
            ]
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)

    def fit(self) -> Path:
        cfg = self.cfg
        self._tb = None
        if self.rank == 0:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(self.out / "tb"))
            except ImportError:
                pass
        while self.state["epoch"] < cfg.epochs:
            epoch = self.state["epoch"]
            self.dataset.set_epoch(epoch)
            batches = _batches(len(self.dataset), cfg, epoch, self.rank, self.world)
            if cfg.max_steps_per_epoch:
                batches = batches[: cfg.max_steps_per_epoch]
            done = self.state["step"]
            self.model.train()
            bar = progress_bar(
                cfg.progress and self.rank == 0,
                total=len(batches),
                initial=done,
                desc=f"epoch {epoch + 1}/{cfg.epochs}",
            )
            t0 = time.perf_counter()
            for k, samples in enumerate(self._loader(batches[done:]), start=done):
                m = self.step(samples, epoch, k)
                self.state["step"] = k + 1
                rate = cfg.batch_size * (k + 1 - done) / (time.perf_counter() - t0)
                bar.update(1)
                bar.set_postfix(loss=f"{m['loss']:.3f}", pairs_s=f"{rate:.2f}")
                self._log(
                    {
                        "epoch": epoch,
                        "step": self._global_step(epoch, k),
                        "lr": self.sched.get_last_lr()[0] * self._warmup(epoch, k),
                        "pairs_per_s": rate,
                        "time": time.time(),
                        **m,
                    }
                )
                if cfg.checkpoint_every and (k + 1) % cfg.checkpoint_every == 0:
                    self._save(CHECKPOINT)
            bar.close()
            self.sched.step()
            self.state.update(epoch=epoch + 1, step=0)
            if self.val is not None and self.rank == 0:
                v = validate(self.model, self.val, cfg, self.device)
                fmr, ir = v["fmr"], v["ir"]
                vals = {f"val_{k}": x for k, x in v.items()}
                self.state["history"].append({"epoch": epoch + 1, **vals})
                self._log(
                    {
                        "epoch": epoch + 1,
                        "step": self._global_step(epoch + 1, 0),
                        **vals,
                        "time": time.time(),
                    }
                )
                # Best by FMR, ties (common early on, when FMR is 0) broken by inlier ratio;
                # select: rr puts validation registration recall first.
                rr = v["rr"] if cfg.select == "rr" and not math.isnan(v["rr"]) else 0.0
                best = (
                    self.state.get("best_rr", -1.0),
                    self.state["best_fmr"],
                    self.state.get("best_ir", -1.0),
                )
                if (rr, fmr, ir) > best:
                    self.state.update(best_rr=rr, best_fmr=fmr, best_ir=ir)
                    self._save(BEST)
            self._save(CHECKPOINT)
        return self.export()

    def _warmup(self, epoch: int, k: int) -> float:
        """Linear warm-up factor of step ``k`` of ``epoch``: (n + 1) / warmup_steps."""
        n = self._global_step(epoch, k)
        w = self.cfg.warmup_steps
        return 1.0 if w <= 0 or n >= w else (n + 1) / w

    def _global_step(self, epoch: int, k: int) -> int:
        per = len(self.dataset) // self.cfg.batch_size
        if self.cfg.max_steps_per_epoch:
            per = min(per, self.cfg.max_steps_per_epoch)
        return epoch * per + k

    def export(self) -> Path:
        """``OUT/model.safetensors`` + ``OUT/model.json``: the best validated weights (the last
        ones without validation)."""
        path = self.out / "model.safetensors"
        if self.rank:
            return path
        best = self.out / BEST
        model = self.model
        if best.is_file():
            from safetensors.torch import load_file

            model = LAHNet(self.model.config)
            state = load_file(str(best))
            model.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
        return model.save(self.out / "model")


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """The weights of a checkpoint (``checkpoint.safetensors`` or ``best.safetensors``) as a
    model file pair ``out.safetensors`` + ``out.json`` for :func:`lahnet_rs.load_model`."""
    from safetensors import safe_open

    try:
        with safe_open(str(checkpoint), framework="pt") as f:
            meta = json.loads(f.metadata()["state"])
            state = {k[6:]: f.get_tensor(k) for k in f.keys() if k.startswith("model.")}
    except Exception as e:
        raise ValueError(f"cannot read checkpoint {checkpoint}: {e}") from None
    model = LAHNet(LAHNetConfig.from_dict(meta["model_config"]))
    model.load_state_dict(state)
    return model.save(out)


RUN_FILES = (CHECKPOINT, BEST, "metrics.csv", "model.safetensors", "model.json")


def check_out(out: str | Path, *, resume: bool, overwrite: bool) -> None:
    """Refuses to start a fresh run over an earlier one: it would overwrite its checkpoint
    and model and append to its log. ``overwrite`` deletes the earlier run's files first."""
    found = [Path(out) / f for f in RUN_FILES if (Path(out) / f).exists()]
    if not found or resume:
        return
    if not overwrite:
        raise ValueError(
            f"{out} already holds a training run ({found[0].name}); pass --resume to continue "
            "it or --overwrite to replace it"
        )
    for f in found:
        f.unlink()


def train(cfg: TrainConfig, *, resume: bool = False, overwrite: bool = False) -> Path:
    """Trains and exports; returns the path of the exported weights. A fresh run (no
    ``resume``) into a folder holding an earlier run needs ``overwrite``."""
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if int(os.environ.get("RANK", "0")) == 0:
        check_out(cfg.out, resume=resume, overwrite=overwrite)
    trainer = Trainer(cfg)
    if resume:
        trainer.resume()
    return trainer.fit()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lahnet_rs.train", description=__doc__)
    add_arguments(p)
    args = p.parse_args(argv)
    path = train(config_from_args(args), resume=args.resume, overwrite=args.overwrite)
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"exported {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
