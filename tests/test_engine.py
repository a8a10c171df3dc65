"""The torch-free CPU inference engine (ConvNet): the torch network's features, its files,
and bad weights refused with the reason."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file, save_file

import lahnet_rs as lr
from lahnet_rs.model import LAHNet, collate_plans, load_model
from lahnet_rs.model.describe import cpu_engine, describe_plans
from lahnet_rs.model.engine import ConvNet

VOXEL = 0.06
FCGF = dict(group_transformer=False, interaction_transformer=False)


@pytest.fixture(scope="module")
def clouds() -> list[np.ndarray]:
    room = lr.data.synthetic_room(40_000, seed=7)
    c, s = math.cos(0.5), math.sin(0.5)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
    a, b = room[room[:, 0] < 3.0], room[room[:, 0] > 1.8] @ rot.T + np.float32([0.2, -0.3, 0])
    return [a, b, room[room[:, 2] < 1.2]]


def trained_like(seed: int, clouds: list[np.ndarray], **cfg: object) -> LAHNet:
    """A random FCGF-configuration model with non-trivial batch-norm statistics."""
    torch.manual_seed(seed)
    m = LAHNet(**{**FCGF, **cfg})
    plans = [m.plan(lr.voxelize(c, VOXEL)[0]) for c in clouds[:2]]
    m.train()
    with torch.no_grad():
        m(plans[0], plans[1])
    return m.eval()


def torch_features(m: LAHNet, plans: list) -> list[np.ndarray]:
    with torch.no_grad():
        batch = collate_plans(plans)
        return [f.numpy() for f in batch.split(m.forward_batch(batch))]


@pytest.mark.parametrize(
    "cfg",
    [
        {},
        dict(channels=(8, 16, 32, 64), tr_channels=(16, 16, 16, 32), conv1_kernel=3),
        dict(conv1_kernel=5, out_channels=16, normalize=False),
    ],
)
def test_engine_equals_the_torch_network(clouds, cfg) -> None:
    """Each cloud of a batch of three gets the eval-mode torch network's features to 1e-5
    (folded batch norm; the same Rust convolutions, numpy around them)."""
    m = trained_like(1, clouds, **cfg)
    plans = [m.plan(lr.voxelize(c, VOXEL)[0]) for c in clouds]
    want = torch_features(m, plans)
    got = ConvNet.from_model(m).describe(plans)
    assert [g.shape for g in got] == [w.shape for w in want]
    for g, w in zip(got, want, strict=True):
        assert g.dtype == np.float32 and g.flags.c_contiguous
        np.testing.assert_allclose(g, w, atol=1e-5, rtol=1e-5)
    one = ConvNet.from_model(m).describe(plans[1:2])[0]  # a cloud alone: the same bits
    np.testing.assert_array_equal(one, got[1])


def test_load_reads_the_saved_files_and_the_bundled_weights(tmp_path: Path, clouds) -> None:
    m = trained_like(2, clouds, voxel_size=0.07)
    m.save(tmp_path / "m")
    plans = [m.plan(lr.voxelize(c, VOXEL)[0]) for c in clouds[:2]]
    loaded = ConvNet.load(tmp_path / "m.json")
    assert loaded.config == m.config and loaded.config.voxel_size == 0.07
    for g, w in zip(loaded.describe(plans), ConvNet.from_model(m).describe(plans), strict=True):
        np.testing.assert_array_equal(g, w)
    shipped = ConvNet.load(lr.pipeline.WEIGHTS / "default")
    ref = load_model(lr.pipeline.WEIGHTS / "default")
    plans = [shipped.plan(lr.voxelize(c, 0.05)[0]) for c in clouds[:2]]
    for g, w in zip(shipped.describe(plans), torch_features(ref, plans), strict=True):
        np.testing.assert_allclose(g, w, atol=1e-5)


def test_every_cpu_entry_point_describes_with_the_engine(clouds, monkeypatch) -> None:
    """extract_features of a torch model, of its ConvNet and of the search's batch agree
    exactly; the engine follows weight changes; LAHNET_SPARSE=torch and transformer
    models take the torch path, to 1e-5 of the engine."""
    import lahnet_rs.model.sparse as sparse

    monkeypatch.setattr(sparse, "BACKEND", "auto")
    m = trained_like(3, clouds)
    a, b = clouds[:2]
    via_torch_model = lr.extract_features(m, a, b, voxel_size=VOXEL)
    via_engine = lr.extract_features(ConvNet.from_model(m), a, b, voxel_size=VOXEL)
    for x, y in zip(via_torch_model, via_engine, strict=True):
        np.testing.assert_array_equal(x, y)
    engine = cpu_engine(m)
    assert engine is not None and cpu_engine(m) is engine
    with torch.no_grad():
        m.backbone.final.bias.add_(0.25)
    assert cpu_engine(m) is not engine
    monkeypatch.setattr(sparse, "BACKEND", "torch")
    assert cpu_engine(m) is None
    plans = [m.plan(lr.voxelize(c, VOXEL)[0]) for c in (a, b)]
    by_torch = describe_plans(m, plans)
    monkeypatch.setattr(sparse, "BACKEND", "auto")
    for x, y in zip(by_torch, describe_plans(m, plans), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-5)
    torch.manual_seed(0)
    assert cpu_engine(LAHNet(group_transformer=True, interaction_transformer=False)) is None


def test_bad_weights_and_uses_are_refused(tmp_path: Path, clouds) -> None:
    m = trained_like(4, clouds)
    m.save(tmp_path / "m")
    good = load_file(str(tmp_path / "m.safetensors"))

    def write(tensors: dict) -> Path:
        save_file(tensors, str(tmp_path / "m.safetensors"))
        return tmp_path / "m"

    missing = {k: v for k, v in good.items() if k != "backbone.head.weight"}
    with pytest.raises(ValueError, match=r"lack backbone\.head\.weight"):
        ConvNet.load(write(missing))
    shape = {**good, "backbone.final.bias": np.zeros(5, np.float32)}
    with pytest.raises(ValueError, match=r"final\.bias has shape"):
        ConvNet.load(write(shape))
    dtype = {**good, "backbone.final.bias": good["backbone.final.bias"].astype(np.float64)}
    with pytest.raises(ValueError, match="not float32"):
        ConvNet.load(write(dtype))
    extra = {**good, "gt.0.attn.out.weight": np.zeros((2, 2), np.float32)}
    with pytest.raises(ValueError, match="no place for"):
        ConvNet.load(write(extra))
    (tmp_path / "m.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(ValueError, match="cannot read weights"):
        ConvNet.load(tmp_path / "m")
    with pytest.raises(ValueError, match="not found"):
        ConvNet.load(tmp_path / "absent")
    with pytest.raises(ValueError, match="no transformers"):
        ConvNet(LAHNet(group_transformer=True).config, good)
    net = ConvNet.from_model(m)
    assert net.to("cpu") is net and net.to(torch.device("cpu")) is net and net.to(None) is net
    with pytest.raises(ValueError, match="runs on the CPU"):
        net.to("cuda")
    with pytest.raises(ValueError, match="at least one plan"):
        net.describe([])


def test_two_grids_average_each_points_features_over_both_voxels(clouds) -> None:
    """grids=2: a kept point's feature is the unit mean of its voxel's feature and of the
    feature of the voxel holding it in the grid offset by half a voxel (a dictionary
    reference); the points are those of one grid; other counts are refused."""
    from lahnet_rs.model.describe import describe_clouds

    m = ConvNet.from_model(trained_like(5, clouds))
    v = 0.08
    a, b = clouds[0], clouds[1]
    (pa, pb), (fa, fb) = describe_clouds(m, [a, b], v, grids=2)
    (qa, qb), (ga, gb) = describe_clouds(m, [a, b], v, grids=1)
    np.testing.assert_array_equal(pa, qa)
    np.testing.assert_array_equal(pb, qb)
    for cloud, kept, plain, got in ((a, pa, ga, fa), (b, pb, gb, fb)):
        shifted = cloud + np.float32(v / 2)
        coords, _ = lr.voxelize(shifted, v)
        other = m.describe([m.plan(coords)])[0]
        row = {tuple(c): i for i, c in enumerate(coords.tolist())}
        keys = np.floor((kept + np.float32(v / 2)).astype(np.float64) / v).astype(int)
        want = plain + other[[row[tuple(k)] for k in keys.tolist()]]
        want /= np.linalg.norm(want, axis=1, keepdims=True)
        np.testing.assert_allclose(got, want, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1, atol=1e-5)
        assert not np.allclose(got, plain, atol=1e-3)
    _, sf, _, tf = lr.extract_features(m, a, b, voxel_size=v, grids=2)
    np.testing.assert_array_equal(sf, fa)
    np.testing.assert_array_equal(tf, fb)
    for bad in (0, 3, True, "2"):
        with pytest.raises(ValueError, match="grids"):
            describe_clouds(m, [a], v, grids=bad)
    with pytest.raises(ValueError, match="grids"):
        lr.register(a, b, model=m, voxel_size=v, grids=3)
    from lahnet_rs.evaluate import EvalConfig

    with pytest.raises(ValueError, match="grids"):
        EvalConfig(benchmark="3DMatch", data_root=".", out="unused", grids=0)


def test_features_do_not_depend_on_the_thread_count(clouds) -> None:
    net = ConvNet.load(lr.pipeline.WEIGHTS / "default")
    a, b = clouds[0], clouds[1]
    runs = []
    for n in (1, 2, 4):
        with lr.num_threads(n):
            runs.append(lr.extract_features(net, a, b, voxel_size=0.05, grids=2))
    for other in runs[1:]:
        for x, y in zip(runs[0], other, strict=True):
            np.testing.assert_array_equal(x, y)
