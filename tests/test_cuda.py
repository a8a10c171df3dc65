"""The torch path on CUDA against the CPU (Rust) path: sparse convolution, the first layer,
the network, inference and a training step. Skipped without a CUDA device; run on a GPU
machine through scripts/gpu_check.sh."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import lahnet_rs as lr
from lahnet_rs.model import collate_plans, geometry_plan, sparse_conv
from lahnet_rs.model.sparse import occupancy_conv

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def cloud(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.unique(rng.integers(0, 40, (8000, 3)).astype(np.int32), axis=0)


def test_sparse_conv_on_cuda_equals_cpu() -> None:
    rng = np.random.default_rng(1)
    plan = collate_plans([geometry_plan(cloud(), levels=3, windows=(), conv1_map=True)])
    gpu = collate_plans([geometry_plan(cloud(), levels=3, windows=(), conv1_map=True)], "cuda")
    cases = [
        ("conv1", 1, 16, False),
        ("sub3", 16, 32, False),
        ("down", 16, 32, False),
        ("up", 64, 32, True),
    ]
    for kind, cin, cout, tr in cases:
        pick = {
            "conv1": lambda p: p.conv1,
            "sub3": lambda p: p.sub3[0],
            "down": lambda p: p.down[0],
            "up": lambda p: p.down[1],
        }[kind]
        km, kg = pick(plan), pick(gpu)
        n = km.n_out if tr else km.n_in
        x = torch.from_numpy(rng.standard_normal((n, cin)).astype(np.float32))
        w = torch.from_numpy(rng.standard_normal((km.volume, cin, cout)).astype(np.float32))
        outs = []
        for dev, kmap in (("cpu", km), ("cuda", kg)):
            xx = x.to(dev).requires_grad_()
            ww = w.to(dev).requires_grad_()
            out = sparse_conv(xx, ww, kmap, transpose=tr)
            out.square().sum().backward()
            outs.append([t.detach().cpu() for t in (out, xx.grad, ww.grad)])
        for a, b in zip(*outs, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-2)
    w = torch.randn(343, 1, 16)
    torch.testing.assert_close(
        occupancy_conv(w.cuda(), gpu.occupancy).cpu(),
        occupancy_conv(w, plan.occupancy),
        rtol=1e-4,
        atol=1e-4,
    )


def test_network_and_inference_on_cuda_equal_cpu(real_dir) -> None:
    src, tgt = (lr.read_points(real_dir / f"cloud_bin_{i}.ply") for i in (0, 1))
    from lahnet_rs.model import extract_features
    from lahnet_rs.pipeline import resolve_model

    cpu = resolve_model("default")
    gpu = resolve_model("default", "cuda")
    a = extract_features(cpu, src, tgt, voxel_size=0.05)
    b = extract_features(gpu, src, tgt, voxel_size=0.05)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-3, atol=1e-3)
    r = lr.register(src, tgt, device="cuda")
    assert r.transform.shape == (4, 4)


def test_training_steps_on_cuda(tmp_path) -> None:
    from lahnet_rs.data import synth_indoor
    from lahnet_rs.train import TrainConfig, Trainer

    synth_indoor(tmp_path / "d", 4, seed=2)
    cfg = TrainConfig(
        data=[str(tmp_path / "d")],
        out=str(tmp_path / "o"),
        epochs=1,
        batch_size=2,
        progress=False,
        voxel_size=0.05,
        model={"channels": [16, 32, 64, 128], "tr_channels": [32, 32, 32, 64]},
    )
    trainer = Trainer(cfg)
    assert trainer.device.type == "cuda"
    trainer.fit()
    assert (tmp_path / "o" / "checkpoint.safetensors").is_file()
