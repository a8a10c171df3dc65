"""Training: resume bit for bit, distributed (gloo) = one process, mixed precision, crops of
unlabelled scans, the command line."""

from __future__ import annotations

import csv
import multiprocessing as mp
import os
import socket
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

import lahnet_rs as lr
from lahnet_rs.data import synth_indoor
from lahnet_rs.data.scan import DepthCamera
from lahnet_rs.data.selfsup import crop_pair
from lahnet_rs.train import TrainConfig, Trainer

TINY = {
    "channels": [8, 16, 32, 64],
    "tr_channels": [16, 16, 16, 32],
    "conv1_kernel": 3,
    "gt_windows": [16, 8],
    "gt_heads": [2, 2],
    "gt_head_dims": [4, 16],
    "it_window": 4,
    "it_heads": 2,
    "it_head_dim": 16,
}
CAM = DepthCamera(width=160, height=120, fx=131.0, fy=131.0)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train-data")
    synth_indoor(out, 4, seed=21, camera=CAM, grid=0.04, fragments_per_scene=6)
    return out


def config(data: Path, out: Path, **kw) -> TrainConfig:
    base = dict(
        data=[str(data)],
        out=str(out),
        epochs=2,
        batch_size=2,
        voxel_size=0.1,
        max_steps_per_epoch=2,
        progress=False,
        model=dict(TINY),
        num_pos=128,
        num_neg=64,
    )
    base.update(kw)
    return TrainConfig.from_dict(base)


def weights(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(path))


@pytest.fixture
def one_torch_thread():
    """Torch's multi-threaded CPU kernels reduced in a load-dependent order here: with 2
    threads and the other core busy, two identical runs differed in the last bits (seen on
    SGD and Adam alike); with one thread they never did. Bit-for-bit claims hold per thread."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("opt", ["sgd", "adam"])
@pytest.mark.usefixtures("one_torch_thread")
def test_resume_continues_bit_for_bit(data: Path, tmp_path: Path, monkeypatch, opt: str) -> None:
    cfg = dict(val=str(data), val_pairs=2, checkpoint_every=1, optimizer=opt)
    if opt == "adam":  # moments and step count travel in the checkpoint too
        cfg.update(lr=1e-3, momentum=0.9, safe_radius=0.2)
    Trainer(config(data, tmp_path / "a", **cfg)).fit()
    calls = {"n": 0}
    real_step = Trainer.step

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 4:  # epoch 2, second step: after a mid-epoch checkpoint
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(Trainer, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        Trainer(config(data, tmp_path / "b", **cfg)).fit()
    monkeypatch.setattr(Trainer, "step", real_step)
    t = Trainer(config(data, tmp_path / "b", **cfg))
    assert t.resume() and t.state["epoch"] == 1 and t.state["step"] == 1
    t.fit()
    for name in ("model.safetensors", "checkpoint.safetensors"):
        a, b = weights(tmp_path / "a" / name), weights(tmp_path / "b" / name)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
    rows = list(csv.DictReader(open(tmp_path / "a" / "metrics.csv")))
    assert sum(1 for r in rows if r["val_fmr"]) == 2
    assert all(0 < float(r["val_mutual"]) <= 1 for r in rows if r["val_fmr"])
    # collapse diagnostics are logged with every validation
    assert all(1 <= float(r["val_erank"]) <= 32 for r in rows if r["val_fmr"])
    assert all(-1 <= float(r["val_cos"]) <= 1 for r in rows if r["val_fmr"])
    # The resumed run's log has each step once, as the uninterrupted one.
    resumed = list(csv.DictReader(open(tmp_path / "b" / "metrics.csv")))
    assert [(r["epoch"], r["step"], r["loss"]) for r in resumed] == [
        (r["epoch"], r["step"], r["loss"]) for r in rows
    ]
    model = lr.load_model(tmp_path / "b" / "model")
    assert model.config.channels == (8, 16, 32, 64)
    from lahnet_rs.train import export_checkpoint

    path = export_checkpoint(tmp_path / "b" / "checkpoint.safetensors", tmp_path / "last")
    last = weights(path)
    ck = weights(tmp_path / "b" / "checkpoint.safetensors")
    assert all(torch.equal(last[k], ck[f"model.{k}"]) for k in last)
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        export_checkpoint(tmp_path / "b" / "metrics.csv", tmp_path / "x")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_rank(rank: int, world: int, port: int, cfg: dict) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    lr.set_num_threads(1)
    Trainer(TrainConfig.from_dict(cfg)).fit()
    torch.distributed.destroy_process_group()


def _losses(out: Path) -> np.ndarray:
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    return np.array([float(r["loss"]) for r in rows if r["loss"]])


def test_distributed_gloo_matches_one_process(data: Path, tmp_path: Path) -> None:
    one = config(data, tmp_path / "one")
    Trainer(one).fit()
    ddp = asdict(config(data, tmp_path / "ddp"))
    ctx = mp.get_context("fork")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_rank, args=(r, 2, port, ddp)) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(300)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    a, b = _losses(tmp_path / "one"), _losses(tmp_path / "ddp")
    assert len(a) == len(b) == 4
    np.testing.assert_allclose(b, a, rtol=1e-4)
    wa, wb = (
        weights(tmp_path / "one" / "model.safetensors"),
        weights(tmp_path / "ddp" / "model.safetensors"),
    )
    for k in wa:
        torch.testing.assert_close(wb[k], wa[k], atol=1e-3, rtol=1e-3)


def test_mixed_precision_step_on_cpu(data: Path, tmp_path: Path) -> None:
    t = Trainer(config(data, tmp_path / "amp", amp="bf16", epochs=1, max_steps_per_epoch=1))
    t.fit()
    loss = _losses(tmp_path / "amp")
    assert len(loss) == 1 and np.isfinite(loss).all()
    with pytest.raises(ValueError, match="amp"):
        config(data, tmp_path, amp="int8")


def test_crops_of_a_scan_are_aligned_by_identity(data: Path) -> None:
    scan = lr.read_points(next(data.rglob("cloud_bin_*.ply")))
    rng = np.random.default_rng(0)
    for _ in range(3):
        a, b = crop_pair(scan, rng, overlap=(0.3, 0.7))
        assert min(len(a), len(b)) > 0.2 * len(scan) * 0.5
        ov = lr.overlap_ratio(a, b, np.eye(4), 0.05)
        assert 0.2 < ov < 0.9, ov
        # Shifted by 1 m, the crops no longer overlap: the identity is their ground truth.
        shifted = np.eye(4)
        shifted[0, 3] = 1.0
        assert lr.overlap_ratio(a, b, shifted, 0.05) < ov / 2


def test_self_supervised_mixes_with_labelled_pairs(data: Path, tmp_path: Path) -> None:
    scans = tmp_path / "scans"
    scans.mkdir()
    for k, f in enumerate(sorted(data.rglob("cloud_bin_*.ply"))[:2]):
        lr.io.write_points(scans / f"scan{k}.npy", lr.read_points(f))
    t = Trainer(
        config(data, tmp_path / "ss", self_supervised=[str(scans)], epochs=1, max_steps_per_epoch=3)
    )
    assert len(t.dataset) == 4 + 2
    t.fit()
    assert len(_losses(tmp_path / "ss")) == 3
    with pytest.raises(ValueError, match="no point files"):
        Trainer(config(data, tmp_path / "x", self_supervised=[str(tmp_path / "empty")]))


def test_batch_larger_than_the_data_is_refused(data: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot fill a batch"):
        Trainer(config(data, tmp_path / "big", batch_size=8))


def test_train_cli(data: Path, tmp_path: Path) -> None:
    import json

    from lahnet_rs.cli import main

    cfg = tmp_path / "c.json"
    cfg.write_text(
        json.dumps(
            {
                "voxel_size": 0.1,
                "model": TINY,
                "num_pos": 64,
                "num_neg": 32,
                "progress": False,
                "max_steps_per_epoch": 1,
            }
        )
    )
    out = tmp_path / "cli"
    rc = main(
        [
            "train",
            "--config",
            str(cfg),
            "--data",
            str(data),
            "--epochs",
            "1",
            "--out",
            str(out),
            "--batch-size",
            "2",
            "--set",
            "seed=3",
        ]
    )
    assert rc == 0 and (out / "model.safetensors").is_file() and (out / "model.json").is_file()
    assert lr.load_model(out / "model").config.seed == 3
    assert main(["train", "--config", str(cfg), "--out", str(out), "--epochs", "1"]) == 2
    assert main(["train", "--data", str(data), "--set", "nonsense=1"]) == 2


@pytest.mark.parametrize("source", ["labelled", "self-supervised"])
def test_short_training_raises_held_out_fmr(tmp_path: Path, source: str) -> None:
    """Forty steps on four labelled pairs, or on crop pairs of the same rooms' single scans
    (no ground truth used), make the loss fall and lift FMR on held-out labelled pairs of
    other rooms well above the untrained network's. The pairs are written in the room's frame
    (identity ground truth) so that learning is not held up by rotation invariance, which
    takes far longer than a test may (docs/training.md); there even an untrained network
    reaches IR 5 %, so FMR is counted at tau2 = 10 %."""
    from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
    from lahnet_rs.train import validation_fmr

    train, val = tmp_path / "train", tmp_path / "val"
    cam = DepthCamera(width=320, height=240, fx=262.5, fy=262.5)
    synth_indoor(train, 4, seed=31, camera=cam, grid=0.03, world_frame=True)
    synth_indoor(val, 4, seed=32, camera=cam, grid=0.03, world_frame=True)
    data = {"data": [str(train)]} if source == "labelled" else {"self_supervised": [str(train)]}
    cfg = TrainConfig.from_dict(
        dict(
            **data,
            max_steps_per_epoch=2,
            val_pairs=4,
            val_points=2000,
            tau2=0.1,
            out=str(tmp_path / "run"),
            epochs=20,
            batch_size=2,
            voxel_size=0.06,
            rotation_deg=0,
            optimizer="adam",
            lr=1e-3,
            momentum=0.9,
            progress=False,
            model={
                "channels": [16, 32, 64, 128],
                "tr_channels": [32, 32, 32, 64],
                "conv1_kernel": 5,
                "group_transformer": False,
                "interaction_transformer": False,
            },
        )
    )
    trainer = Trainer(cfg)
    bench = ThreeDMatchBenchmark(val)
    fmr0, ir0, _ = validation_fmr(trainer.model, bench, cfg, trainer.device)
    trainer.fit()
    with open(tmp_path / "run" / "metrics.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f)]
    fmr1, ir1, _ = validation_fmr(trainer.model, bench, cfg, trainer.device)
    print(
        f"loss {np.mean(losses[:4]):.3f} -> {np.mean(losses[-4:]):.3f}; held-out FMR "
        f"{fmr0:.2f} -> {fmr1:.2f}, IR {ir0:.3f} -> {ir1:.3f}"
    )
    assert np.mean(losses[-4:]) < 0.9 * np.mean(losses[:4])
    # Measured with the realistic-size fragments (>= 1.5 m, >= 2000 voxels of 5 cm): IR
    # 0.090 -> 0.143 and FMR 0.25 -> 1.00 (labelled); untrained IR is higher on the larger
    # fragments, so the IR factor is 1.4 rather than the 1.6 of the smaller ones.
    assert ir1 > 1.4 * ir0
    assert fmr1 >= 0.75 and fmr1 >= fmr0 + 0.5


def test_warm_start_adds_transformers_to_fcgf_weights(tmp_path) -> None:
    """init_weights + model overrides: the backbone loads, new transformer blocks start at
    zero, so the warm-started LAHNet computes exactly the FCGF features it came from."""
    from lahnet_rs.train import warm_start

    torch.manual_seed(0)
    fcgf = lr.LAHNet(
        group_transformer=False,
        interaction_transformer=False,
        channels=(8, 16, 32, 64),
        tr_channels=(16, 16, 16, 32),
    )
    fcgf.eval().save(tmp_path / "fcgf")
    full = warm_start(
        str(tmp_path / "fcgf"),
        {"group_transformer": True, "interaction_transformer": True, "it_partner": "cosine"},
    ).eval()
    assert full.it is not None and full.it.partner == "cosine" and len(full.gt) == 2
    room = lr.data.synthetic_room(20_000, seed=3)
    a = lr.voxelize(room[room[:, 0] < 3], 0.08)[0]
    b = lr.voxelize(room[room[:, 0] > 1], 0.08)[0]
    with torch.no_grad():
        want = fcgf(fcgf.plan(a), fcgf.plan(b))
        got = full(full.plan(a), full.plan(b))
    for w, g in zip(want, got, strict=True):
        torch.testing.assert_close(g, w)
    with pytest.raises(ValueError, match="do not fit"):
        warm_start(str(tmp_path / "fcgf"), {"channels": [16, 32, 64, 128]})


def test_transformer_optimiser_switches(data: Path, tmp_path: Path, one_torch_thread) -> None:
    """transformer_lr_scale puts the GT/IT blocks in their own group; warmup_steps ramps the
    logged and applied rate linearly; grad_clip bounds the gradient's global norm."""
    from lahnet_rs.train import param_groups

    full = dict(TINY, group_transformer=True, interaction_transformer=True)
    cfg = config(data, tmp_path / "s", model=full, lr=1e-3, transformer_lr_scale=0.1)
    t = Trainer(cfg)
    back, tr = t.opt.param_groups
    assert back["lr"] == 1e-3 and tr["lr"] == pytest.approx(1e-4)
    names = {id(p): n for n, p in t.model.named_parameters()}
    assert all(names[id(p)].startswith(("gt.", "it.")) for p in tr["params"])
    assert len(back["params"]) + len(tr["params"]) == len(list(t.model.parameters()))
    bare = dict(TINY, group_transformer=False, interaction_transformer=False)
    fcgf = config(data, tmp_path / "f", model=bare, transformer_lr_scale=0.1)  # one group
    assert len(param_groups(Trainer(fcgf).model, fcgf)) == 1

    w = config(data, tmp_path / "w", lr=1e-3, warmup_steps=3, epochs=2, max_steps_per_epoch=2)
    Trainer(w).fit()
    rows = np.genfromtxt(tmp_path / "w" / "metrics.csv", delimiter=",", names=True)
    lrs = rows["lr"][~np.isnan(rows["loss"])]  # 2 steps per epoch, gamma 0.99 per epoch
    np.testing.assert_allclose(lrs, np.array([1 / 3, 2 / 3, 0.99, 0.99]) * 1e-3)

    seen = []
    clip = Trainer(config(data, tmp_path / "c", grad_clip=1e-3, epochs=1, max_steps_per_epoch=1))

    def spy(opt, args, kwargs):
        g = torch.cat([p.grad.flatten() for p in clip.model.parameters() if p.grad is not None])
        seen.append(float(g.norm()))

    clip.opt.register_step_pre_hook(spy)
    clip.fit()
    assert seen and seen[0] <= 1e-3 * (1 + 1e-4)
    with pytest.raises(ValueError, match="grad_clip"):
        config(data, tmp_path, grad_clip=-1.0)
