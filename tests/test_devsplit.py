"""The dev scene's fixed split: dev-val fragments (redkitchen 30-59) never enter training."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from lahnet_rs.data.devsplit import DEV_SCENE, guard_training, is_dev_val, split_fragments
from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
from lahnet_rs.train import TrainConfig, training_pairs

SHARED = Path(os.environ.get("LAHNET_SHARED", Path(__file__).resolve().parents[2] / "shared"))
DEV = SHARED / "data" / "real" / "3dmatch-dev"
GT = SHARED / "data" / "real" / "benchmarks"


@pytest.fixture(scope="module")
def dev_root():
    if not (DEV / DEV_SCENE / "cloud_bin_59.pth").is_file():
        pytest.skip(f"the real dev scene is not at {DEV} (it lives in the shared/ folder)")
    return DEV


def test_split_names_and_paths(tmp_path):
    assert list(split_fragments("dev-train")) == list(range(30))
    assert list(split_fragments("dev-val")) == list(range(30, 60))
    with pytest.raises(ValueError, match="split must be"):
        split_fragments("test")
    scene = tmp_path / DEV_SCENE
    assert is_dev_val(scene / "cloud_bin_30.pth") and is_dev_val(scene / "cloud_bin_59.ply")
    assert not is_dev_val(scene / "cloud_bin_29.pth")
    assert is_dev_val(tmp_path / f"3dmatch_{DEV_SCENE}" / "cloud_bin_45.ply")
    assert not is_dev_val(tmp_path / "other-scene" / "cloud_bin_45.ply")
    guard_training([scene / "cloud_bin_3.pth"])
    with pytest.raises(ValueError, match="dev-val"):
        guard_training([scene / "cloud_bin_3.pth", scene / "cloud_bin_44.pth"])


def test_guard_stops_scans_of_the_dev_scene(tmp_path):
    scene = tmp_path / DEV_SCENE
    scene.mkdir()
    for k in (2, 40):
        np.save(scene / f"cloud_bin_{k}.npy", np.zeros((10, 3), np.float32))
    with pytest.raises(ValueError, match="dev-val"):
        training_pairs(TrainConfig(self_supervised=[str(tmp_path)]))
    kept = training_pairs(TrainConfig(self_supervised=[str(tmp_path)], split="dev-train"))
    assert [p.path.name for p in kept] == ["cloud_bin_2.npy"]


def test_benchmark_split_counts(dev_root):
    for bench, n_train, n_val in (("3DMatch", 232, 104), ("3DLoMatch", 100, 81)):
        tr = ThreeDMatchBenchmark(dev_root, bench, GT, split="dev-train")
        va = ThreeDMatchBenchmark(dev_root, bench, GT, split="dev-val")
        assert (len(tr), len(va)) == (n_train, n_val)
        assert all(p.i < 30 and p.j < 30 for p in tr.pairs)
        assert all(p.i >= 30 and p.j >= 30 for p in va.pairs)


def test_training_takes_dev_train_only(dev_root):
    cfg = TrainConfig(
        data=[str(dev_root)],
        benchmarks_dir=str(GT),
        split="dev-train",
        self_supervised=[str(dev_root / DEV_SCENE)],
    )
    items = training_pairs(cfg)
    files = []
    for it in items:
        files += [it.path] if hasattr(it, "path") else [it.source, it.target]
    assert len(items) == 232 + 30
    assert not any(is_dev_val(f) for f in files)
    assert any(f.name == "cloud_bin_29.pth" for f in files)
    # Without the split, the scene's scans reach into dev-val: refused.
    with pytest.raises(ValueError, match="dev-val"):
        training_pairs(TrainConfig(self_supervised=[str(dev_root / DEV_SCENE)]))


def test_evaluate_split_and_settings_guard(dev_root, tmp_path):
    from lahnet_rs.evaluate import EvalConfig, benchmark_pairs, check_settings

    cfg = EvalConfig(
        benchmark="3DLoMatch",
        data_root=str(dev_root),
        benchmarks_dir=str(GT),
        split="dev-val",
        out=str(tmp_path / "ev"),
    )
    pairs = benchmark_pairs(cfg)
    assert len(pairs) == 81 and all(p.i >= 30 and p.j >= 30 for p in pairs)
    (tmp_path / "ev").mkdir()
    check_settings(cfg)
    check_settings(cfg)  # same settings: fine
    cfg.estimator = "sc2"
    with pytest.raises(ValueError, match="estimator"):
        check_settings(cfg)
    with pytest.raises(ValueError, match="split"):
        EvalConfig(benchmark="KITTI", data_root=str(tmp_path), split="dev-val")


def test_split_mixes_dev_train_with_other_folders(dev_root, tmp_path):
    from lahnet_rs.data.synthetic import synth_indoor

    synth_indoor(tmp_path / "syn", 2, seed=3)
    other = tmp_path / "scans" / "other-scene"
    other.mkdir(parents=True)
    np.save(other / "cloud_bin_45.npy", np.zeros((10, 3), np.float32))
    cfg = TrainConfig(
        data=[str(dev_root), str(tmp_path / "syn")],
        benchmarks_dir=str(GT),
        split="dev-train",
        self_supervised=[str(dev_root / DEV_SCENE), str(tmp_path / "scans")],
    )
    items = training_pairs(cfg)
    files = []
    for it in items:
        files += [it.path] if hasattr(it, "path") else [it.source, it.target]
    assert len(items) == 232 + 2 + 30 + 1  # the split keeps other scenes whole
    assert not any(is_dev_val(f) for f in files)
    assert any(f.parent.name.startswith("synth-3") for f in files)


def test_real_fragment_pth_reads():
    """A dev fragment in Predator's layout: a legacy (pre-1.6) pickle of a float64 array,
    which torch's own weights_only loader refuses (lahnet_rs.legacy_pth reads it)."""
    import lahnet_rs as lr

    path = DEV / DEV_SCENE / "cloud_bin_7.pth"
    if not path.is_file():
        pytest.skip(f"real dev fragments not found at {path.parent}")
    pts = lr.read_points(path)
    assert pts.shape == (16649, 3) and pts.dtype == np.float32 and np.isfinite(pts).all()
    assert 0.5 < float(np.ptp(pts, axis=0).max()) < 10  # metres, a room-sized fragment
