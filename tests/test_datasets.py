"""Benchmark readers (3DMatch layout, KITTI, training layouts), the synthetic generator and
the torch pair dataset."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

import lahnet_rs as lr
from lahnet_rs.data.collate import PairDataset, collate_pairs
from lahnet_rs.data.kitti import (
    VELO_TO_CAM,
    KITTIOdometry,
    odometry_transform,
    read_pair_list,
    select_pairs,
    write_pair_list,
)
from lahnet_rs.data.scan import DepthCamera, Lidar
from lahnet_rs.data.synthetic import synth_indoor, synth_outdoor
from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
from lahnet_rs.data.training import (
    benchmark_pairs,
    fcgf_pairs,
    geotransformer_pairs,
    predator_pairs,
)
from lahnet_rs.metrics import rre, rte

SMALL_CAM = DepthCamera(width=200, height=150, fx=164.0, fy=164.0)


# -- the real 3DMatch benchmark files ------------------------------------------------------


def test_real_benchmark_pairs_and_ground_truth(real_dir: Path) -> None:
    root = real_dir.parent
    bench = ThreeDMatchBenchmark(root, missing="skip")
    assert [(p.i, p.j) for p in bench.pairs] == [(0, 1), (0, 4), (1, 4)]
    assert bench.scenes == ["7-scenes-redkitchen"]
    for pair in bench:
        assert pair.source_path.name == f"cloud_bin_{pair.j}.ply"
        assert pair.info.shape == (6, 6) and pair.info[0, 0] > 0
        assert np.allclose(pair.info, pair.info.T)
        good = lr.overlap_ratio(pair.source, pair.target, pair.transform, 0.05)
        bad = lr.overlap_ratio(pair.source, pair.target, np.linalg.inv(pair.transform), 0.05)
        assert good > 0.4 and bad < 0.2, (pair.i, pair.j, good, bad)
        assert abs(good - pair.overlap) < 0.05
    assert [p.consecutive for p in bench.pairs] == [True, False, False]
    with pytest.raises(ValueError, match="missing='skip'"):
        ThreeDMatchBenchmark(root)
    lo = ThreeDMatchBenchmark(root, "3DLoMatch", missing="skip")
    assert all(p.overlap is None or p.overlap < 0.31 for p in lo.pairs)


def test_benchmark_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a directory"):
        ThreeDMatchBenchmark(tmp_path / "nothing")
    with pytest.raises(ValueError, match="no 3DMatch ground truth"):
        ThreeDMatchBenchmark(tmp_path)
    with pytest.raises(ValueError, match="missing must be"):
        ThreeDMatchBenchmark(tmp_path, missing="ignore")


# -- synthetic indoor benchmark ------------------------------------------------------------


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    rep = synth_indoor(out, 6, overlap=(0.3, 1.0), seed=11, camera=SMALL_CAM, fragments_per_scene=6)
    assert rep.pairs == 6
    return out


def test_synthetic_pairs_in_band_and_aligned_by_ground_truth(synth_dir: Path) -> None:
    bench = ThreeDMatchBenchmark(synth_dir)
    assert len(bench) == 6
    for pair in bench:
        assert 0.3 < pair.overlap <= 1.0
        ov = lr.overlap_ratio(pair.source, pair.target, pair.transform, 0.0375)
        assert abs(ov - pair.overlap) < 1e-3
        wrong = lr.overlap_ratio(pair.source, pair.target, np.linalg.inv(pair.transform), 0.0375)
        assert ov > wrong + 0.1
        assert pair.info[0, 0] > 100 and np.allclose(pair.info, pair.info.T)
        # Fragments are in the camera frame of their first view: depth along +z.
        assert np.median(pair.source[:, 2]) > 0.5


def test_synthetic_generation_is_deterministic(synth_dir: Path, tmp_path: Path) -> None:
    synth_indoor(tmp_path, 6, overlap=(0.3, 1.0), seed=11, camera=SMALL_CAM, fragments_per_scene=6)
    a = sorted(p.relative_to(synth_dir) for p in synth_dir.rglob("*") if p.is_file())
    b = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert a == b
    for rel in a:
        assert (synth_dir / rel).read_bytes() == (tmp_path / rel).read_bytes(), rel


def test_low_overlap_band(tmp_path: Path) -> None:
    rep = synth_indoor(
        tmp_path, 2, overlap=(0.1, 0.3), seed=2, camera=SMALL_CAM, benchmark="3DLoMatch"
    )
    bench = ThreeDMatchBenchmark(tmp_path, "3DLoMatch")
    assert len(bench) == 2 and all(0.1 < p.overlap <= 0.3 for p in bench.pairs)
    assert len(rep.overlaps) == 2
    with pytest.raises(ValueError, match="band"):
        synth_indoor(tmp_path, 2, overlap=(0.5, 0.2))


def test_scanners_cast_in_tiles_to_the_same_hits() -> None:
    """The scanners hand the caster 8 x 8 tiles of their ray grid (it culls shapes per block
    of consecutive rays): the hits, back in grid order, are those of the rows' order."""
    from lahnet_rs.data.scan import _cast, look_at, tile_order

    order = tile_order(5, 13, 4)
    assert sorted(order.tolist()) == list(range(65)) and order[:4].tolist() == [0, 1, 2, 3]
    assert order[4:8].tolist() == [13, 14, 15, 16]
    shapes = lr.data.scene.indoor_scene(np.random.default_rng(3)).array()
    pose = look_at([1.2, 0.8, 1.4], [3.5, 2.5, 0.9])
    for sensor in (DepthCamera(), Lidar()):
        plain = _cast(shapes, pose, sensor.rays, sensor.max_range)
        tiled = _cast(shapes, pose, sensor.rays, sensor.max_range, sensor.tiles)
        np.testing.assert_array_equal(tiled[0], plain[0])
        np.testing.assert_array_equal(tiled[1], plain[1])
        assert np.isfinite(plain[0]).mean() > 0.5


def test_scenes_have_curved_and_tilted_clutter() -> None:
    from lahnet_rs.data.scene import CUBE, indoor_scene

    rows = indoor_scene(np.random.default_rng(0)).array()
    kinds = rows[:, 0]
    a = rows[:, 1:10].reshape(-1, 3, 3)
    curved = np.isin(kinds, (1, 2)).sum()
    # tilted boxes: a column of A not parallel to a world axis
    cols = a / np.linalg.norm(a, axis=1, keepdims=True)
    tilted = ((kinds == CUBE) & (np.abs(cols).max(axis=1).min(axis=1) < 0.99)).sum()
    assert curved >= 10 and tilted >= 3, (curved, tilted)


# -- KITTI ---------------------------------------------------------------------------------


def test_kitti_pair_selection_on_known_poses() -> None:
    # Camera centres along x at 0, 3, 6, ... metres: "more than 10 m" first at index 4
    # (12 m), so pairs are (0, 3), then from 4: (4, 7), (8, 11), ...
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 0, 3] = 3.0 * np.arange(20)
    assert select_pairs(poses, range(20)) == [(0, 3), (4, 7), (8, 11), (12, 15)]
    # A gap in the scans (FCGF would loop forever): move on one scan and search again.
    gap = [s for s in range(20) if s != 7]
    assert select_pairs(poses, gap) == [(0, 3), (5, 8), (9, 12), (13, 16)]


def test_odometry_transform_convention() -> None:
    rng = np.random.default_rng(0)
    from lahnet_rs.data.scene import random_rotation

    velo = []
    for _ in range(2):
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = random_rotation(rng), rng.normal(size=3)
        velo.append(t)
    cam = [v @ np.linalg.inv(VELO_TO_CAM) for v in velo]
    np.testing.assert_allclose(
        odometry_transform(cam[0], cam[1]), np.linalg.inv(velo[1]) @ velo[0], atol=1e-9
    )


@pytest.fixture(scope="module")
def kitti_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("kitti")
    synth_outdoor(
        out, sequence="08", scans=24, step=1.0, seed=4, lidar=Lidar(beams=32, azimuth_steps=900)
    )
    return out


def test_kitti_layout_icp_and_cache(kitti_dir: Path) -> None:
    pytest.importorskip("small_gicp")
    data = KITTIOdometry(kitti_dir, sequences=(8,))
    assert len(data) >= 2 and all(t1 - t0 >= 8 for _, t0, t1 in data.pairs)
    pair = data[0]
    assert pair.source.shape[1] == 3
    poses = data._poses[8]
    exact = odometry_transform(poses[pair.t0], poses[pair.t1])
    # The synthetic poses are exact; ICP from them must stay within noise.
    assert rre(pair.transform, exact) < 0.2 and rte(pair.transform, exact) < 0.05
    cached = kitti_dir / "icp" / f"8_{pair.t0}_{pair.t1}.npy"
    assert cached.is_file()
    np.testing.assert_array_equal(np.load(cached), pair.transform)
    ex = KITTIOdometry(kitti_dir, sequences=(8,), composition="exact")[0]
    assert rre(ex.transform, exact) < 0.2 and rte(ex.transform, exact) < 0.05
    assert lr.overlap_ratio(pair.source, pair.target, pair.transform, 0.3) > 0.5
    write_pair_list(kitti_dir / "pairs.txt", [pair])
    back = read_pair_list(kitti_dir / "pairs.txt")
    assert (back[0].sequence, back[0].t0, back[0].t1) == (8, pair.t0, pair.t1)
    np.testing.assert_allclose(back[0].transform, pair.transform)


def test_kitti_geotransformer_metadata(tmp_path: Path) -> None:
    t = np.eye(4)
    t[0, 3] = 9.0
    meta = [{"seq_id": 8, "frame0": 14, "frame1": 0, "transform": t}]
    (tmp_path / "test.pkl").write_bytes(pickle.dumps(meta))
    (p,) = read_pair_list(tmp_path / "test.pkl")
    assert (p.sequence, p.t0, p.t1) == (8, 0, 14)
    np.testing.assert_array_equal(p.transform, t)


# -- training layouts ----------------------------------------------------------------------


def test_training_layouts(tmp_path: Path, rng) -> None:
    pts = rng.normal(size=(100, 3)).astype(np.float32)
    np.savez(tmp_path / "scene-a@seq-01_000.npz", pcd=pts)
    np.savez(tmp_path / "scene-a@seq-01_001.npz", pcd=pts)
    (tmp_path / "scene-a@seq-01-0.30.txt").write_text(
        "scene-a@seq-01_000.npz scene-a@seq-01_001.npz 0.812\n"
    )
    (p,) = fcgf_pairs(tmp_path)
    assert p.overlap == pytest.approx(0.812) and np.array_equal(p.transform, np.eye(4))
    assert lr.read_points(p.source).shape == (100, 3)

    rot = np.stack([np.eye(3), np.eye(3)[[1, 0, 2]]])
    trans = np.array([[[1.0], [2.0], [3.0]], [[0.0], [0.0], [1.0]]])
    info = {
        "src": ["train/s/cloud_bin_1.pth", "train/s/cloud_bin_2.pth"],
        "tgt": ["train/s/cloud_bin_0.pth", "train/s/cloud_bin_0.pth"],
        "rot": rot,
        "trans": trans,
        "overlap": np.array([0.5, 0.4]),
    }
    (tmp_path / "train_info.pkl").write_bytes(pickle.dumps(info))
    pp = predator_pairs(tmp_path / "train_info.pkl", tmp_path)
    assert len(pp) == 2 and pp[0].source.name == "cloud_bin_1.pth" and pp[0].scene == "s"
    np.testing.assert_array_equal(pp[0].transform[:3, 3], [1, 2, 3])
    np.testing.assert_array_equal(pp[1].transform[:3, :3], rot[1])

    geo = [
        {
            "pcd0": "s/cloud_bin_0.pth",
            "pcd1": "s/cloud_bin_3.pth",
            "rotation": rot[1],
            "translation": np.array([0.5, 0, 0]),
            "overlap": 0.6,
            "scene_name": "s",
        }
    ]
    (tmp_path / "train.pkl").write_bytes(pickle.dumps(geo))
    (g,) = geotransformer_pairs(tmp_path / "train.pkl", tmp_path)
    assert g.source.name == "cloud_bin_3.pth" and g.target.name == "cloud_bin_0.pth"

    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("echo unsafe",))

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"src": Evil()}))
    with pytest.raises(ValueError, match="refusing"):
        predator_pairs(tmp_path / "evil.pkl", tmp_path)


# -- torch pair dataset --------------------------------------------------------------------


def test_pair_dataset_positives_and_workers(synth_dir: Path) -> None:
    model = lr.LAHNet(gt_windows=(32, 16), it_window=8)
    pairs = benchmark_pairs(ThreeDMatchBenchmark(synth_dir))
    ds = PairDataset(pairs[:4], model.plan, voxel_size=0.05, seed=3)
    s = ds[0]
    t = s.transform
    moved = s.source @ t[:3, :3].T + t[:3, 3]
    d = np.linalg.norm(moved[s.positives[:, 0]] - s.target[s.positives[:, 1]], axis=1)
    assert len(s.positives) > 100 and d.max() <= 0.075 + 1e-5
    assert rre(t, np.eye(4)) > 1.0  # randomly rotated
    # Same seed, epoch and index: same sample; another epoch: another rotation.
    np.testing.assert_array_equal(ds[0].transform, s.transform)
    ds.set_epoch(1)
    assert not np.allclose(ds[0].transform, s.transform)
    ds.set_epoch(0)
    # Plans are built in forked workers, after the parent used the core (regression: the
    # binding once converted results on rayon's global pool, which hangs after fork).
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=2,
        num_workers=2,
        collate_fn=collate_pairs,
        multiprocessing_context="fork",
        timeout=120,
    )
    batches = list(loader)
    assert [len(b) for b in batches] == [2, 2]
    np.testing.assert_array_equal(batches[0][0].positives, s.positives)
    with torch.no_grad():
        fp, _fq = model.eval()(
            [b.source_plan for b in batches[0]], [b.target_plan for b in batches[0]]
        )
    assert fp[0].shape == (len(s.source), 32)


def test_aligned_pairs_keep_only_the_augmentation_rotation(synth_dir: Path) -> None:
    """pair_orientation aligned: the source is turned by the ground-truth rotation first, so
    a pair's relative rotation is the two augmentations' alone (at most twice the bound),
    whatever its own; the positives are the same voxel pairs under the new transform."""
    from dataclasses import replace

    model = lr.LAHNet(gt_windows=(32, 16), it_window=8)
    pair = benchmark_pairs(ThreeDMatchBenchmark(synth_dir))[0]
    turn = np.eye(4)
    c, s_ = np.cos(2.2), np.sin(2.2)  # 126 degrees about y, on top of the pair's own
    turn[:3, :3] = [[c, 0, s_], [0, 1, 0], [-s_, 0, c]]
    big = replace(pair, transform=turn @ pair.transform)

    def loader(path: object) -> np.ndarray:  # the target as if turned with the pair
        pts = lr.read_points(path)
        return pts @ turn[:3, :3].T.astype(np.float32) if path == pair.target else pts

    free = PairDataset([big], model.plan, voxel_size=0.05, rotation=0.0, loader=loader)
    flat = PairDataset(
        [big], model.plan, voxel_size=0.05, rotation=0.0, loader=loader, aligned=True
    )
    assert rre(free[0].transform, np.eye(4)) > 100
    assert rre(flat[0].transform, np.eye(4)) < 1e-4
    ten = PairDataset(
        [big], model.plan, voxel_size=0.05, rotation=np.radians(10), loader=loader, aligned=True
    )
    for epoch in range(3):
        ten.set_epoch(epoch)
        assert 0.1 < rre(ten[0].transform, np.eye(4)) <= 20 + 1e-6
    assert abs(len(flat[0].positives) - len(free[0].positives)) < 0.1 * len(free[0].positives)


def test_aligned_validation_turns_the_source_back(synth_dir: Path) -> None:
    """train.turned_source: the turned source lies on the target under the new transform,
    and an estimate of it maps back to the original pair's through the turn."""
    from lahnet_rs.train import turned_source

    p = ThreeDMatchBenchmark(synth_dir)[0]
    q, turn = turned_source(p)
    np.testing.assert_allclose(q.transform[:3, :3], np.eye(3), atol=1e-9)
    a = q.source @ q.transform[:3, :3].T + q.transform[:3, 3]
    b = p.source @ p.transform[:3, :3].T + p.transform[:3, 3]
    np.testing.assert_allclose(a, b, atol=1e-4)
    np.testing.assert_allclose(q.transform @ turn, p.transform, atol=1e-12)
    with pytest.raises(ValueError, match="pair_orientation"):
        from lahnet_rs.train_config import TrainConfig

        TrainConfig.from_dict({"pair_orientation": "sideways"})


def test_synth_cli(tmp_path: Path, capsys) -> None:
    from lahnet_rs.cli import main

    assert main(["synth", "--out", str(tmp_path / "o"), "--pairs", "1", "--seed", "5"]) == 0
    assert "wrote 1 pairs" in capsys.readouterr().out
    assert len(ThreeDMatchBenchmark(tmp_path / "o")) == 1
    assert main(["synth", "--out", str(tmp_path / "k"), "--mode", "outdoor", "--scans", "3"]) == 0
    assert len(list((tmp_path / "k" / "sequences" / "00" / "velodyne").glob("*.bin"))) == 3
    assert main(["synth", "--out", str(tmp_path / "x"), "--overlap", "0.9-0.2"]) == 2


def test_registration_overlay_png(tmp_path: Path, rng) -> None:
    pytest.importorskip("matplotlib")
    from lahnet_rs.plots import registration_overlay

    pts = rng.normal(size=(500, 3))
    out = registration_overlay(pts, pts + 1, np.eye(4), tmp_path / "o.png", title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_world_frame_pairs_have_identity_ground_truth(tmp_path: Path) -> None:
    from lahnet_rs.correspond import overlap_ratio
    from lahnet_rs.data.scan import DepthCamera
    from lahnet_rs.data.synthetic import OVERLAP_RADIUS
    from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark

    cam = DepthCamera(width=160, height=120, fx=131.0, fy=131.0)
    lr.data.synth_indoor(tmp_path / "w", 3, seed=8, camera=cam, grid=0.04, world_frame=True)
    lr.data.synth_indoor(tmp_path / "c", 3, seed=8, camera=cam, grid=0.04)
    world, cam_frame = ThreeDMatchBenchmark(tmp_path / "w"), ThreeDMatchBenchmark(tmp_path / "c")
    assert len(world) == len(cam_frame) == 3
    for w, c in zip(world, cam_frame, strict=True):
        np.testing.assert_array_equal(w.transform, np.eye(4))
        assert not np.allclose(c.transform, np.eye(4))
        assert overlap_ratio(w.source, w.target, np.eye(4), OVERLAP_RADIUS) == pytest.approx(
            w.overlap, abs=1e-3
        )
        assert w.overlap == pytest.approx(c.overlap, abs=1e-6)
