"""lr.register / lr.estimate / lr.icp and `lahnet register`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark
from lahnet_rs.metrics import rre, rte


@pytest.fixture(scope="module")
def real_pairs(real_dir: Path):
    return list(ThreeDMatchBenchmark(real_dir.parent, missing="skip"))


def test_estimate_recovers_real_pairs_from_contaminated_correspondences(real_pairs) -> None:
    for k, p in enumerate(real_pairs):
        s, t = lr.voxel_downsample(p.source, 0.025), lr.voxel_downsample(p.target, 0.025)
        gt = lr.radius_pairs(s, t, 0.025, p.transform)
        rng = np.random.default_rng(k)
        good = gt[rng.choice(len(gt), 300, replace=False)]
        bad = np.stack([rng.integers(0, len(s), 700), rng.integers(0, len(t), 700)], 1)
        for refine in (False, True):
            reg = lr.estimate(s, t, np.concatenate([good, bad]), refine=refine)
            assert rre(reg.transform, p.transform) < 5 and rte(reg.transform, p.transform) < 0.1
            assert 0.25 < reg.inlier_ratio < 0.35  # 30 % were correct
            assert (reg.icp is not None) == refine and "ransac" in reg.timings


def test_verdict_flags_estimates_from_random_correspondences(real_pairs) -> None:
    p = real_pairs[0]
    s, t = lr.voxel_downsample(p.source, 0.025), lr.voxel_downsample(p.target, 0.025)
    gt = lr.radius_pairs(s, t, 0.025, p.transform)
    rng = np.random.default_rng(0)
    good = lr.estimate(s, t, gt[rng.choice(len(gt), 300, replace=False)])
    assert good.reliable and good.reasons == [] and good.to_json()["reliable"] is True
    noise = np.stack([rng.integers(0, len(s), 2000), rng.integers(0, len(t), 2000)], 1)
    bad = lr.estimate(s, t, noise, max_iterations=2000)
    assert not bad.reliable and any("inlier" in r for r in bad.reasons)
    assert bad.to_json()["reasons"] == bad.reasons


def test_icp_refines_a_perturbed_pose(real_pairs) -> None:
    p = real_pairs[0]
    s, t = lr.voxel_downsample(p.source, 0.02), lr.voxel_downsample(p.target, 0.02)
    off = np.eye(4)
    c, sn = np.cos(0.03), np.sin(0.03)
    off[:3, :3] = [[c, -sn, 0], [sn, c, 0], [0, 0, 1]]
    off[:3, 3] = [0.03, -0.02, 0.01]
    start = off @ p.transform
    res = lr.icp(s, t, start, max_distance=0.1, max_iterations=60)
    assert rre(res.transform, p.transform) < rre(start, p.transform) / 2
    assert rte(res.transform, p.transform) < 0.05 and res.fitness > 0.6
    with pytest.raises(ValueError, match="max_distance"):
        lr.icp(s, t, start, max_distance=0)


def test_register_runs_end_to_end_and_is_deterministic(tmp_path: Path, tiny_model) -> None:
    import torch

    room = lr.data.synthetic_room(30_000, seed=2)
    torch.manual_seed(0)
    model = lr.LAHNet(**tiny_model)
    a = lr.register(room, room + 0.01, model=model, voxel_size=0.08, num_points=500)
    b = lr.register(room, room + 0.01, model=model, voxel_size=0.08, num_points=500)
    np.testing.assert_array_equal(a.transform, b.transform)
    assert a.transform.shape == (4, 4) and np.allclose(a.transform[3], [0, 0, 0, 1])
    assert a.correspondences.shape[1] == 2 and len(a.source_points) <= 500
    assert set(a.timings) >= {"features", "matching", "sc2", "total"}  # the default estimator
    model.save(tmp_path / "m")
    c = lr.register(room, room + 0.01, model=str(tmp_path / "m"), voxel_size=0.08, num_points=500)
    np.testing.assert_array_equal(c.transform, a.transform)
    with pytest.raises(ValueError, match="num_points"):
        lr.register(room, room, model=model, num_points=2)
    with pytest.raises(TypeError, match="model"):
        lr.register(room, room, model=3)


def test_register_defaults_to_the_models_voxel_size(tmp_path: Path, tiny_model) -> None:
    from lahnet_rs.pipeline import model_voxel_size

    room = lr.data.synthetic_room(20_000, seed=4)
    model = lr.LAHNet(**tiny_model, voxel_size=0.12)
    model.save(tmp_path / "m")
    assert model_voxel_size(str(tmp_path / "m")) == 0.12
    assert model_voxel_size(lr.LAHNet(**tiny_model)) == 0.025  # untrained: says nothing
    reg = lr.register(room, room, model=str(tmp_path / "m"), num_points=10**6)
    assert len(reg.source_points) == len(lr.voxel_downsample(room, 0.12))
    reg = lr.register(room, room, model=model, voxel_size=0.2, num_points=10**6)
    assert len(reg.source_points) == len(lr.voxel_downsample(room, 0.2))


def test_register_loads_a_saved_model_once_until_its_files_change(
    tmp_path: Path, tiny_model
) -> None:
    from lahnet_rs.pipeline import model_for_inference

    assert model_for_inference("default", None) is model_for_inference("default", None)
    lr.LAHNet(**tiny_model, voxel_size=0.12).save(tmp_path / "m")
    first = model_for_inference(str(tmp_path / "m"), None)
    assert model_for_inference(tmp_path / "m.safetensors", None) is first
    lr.LAHNet(**tiny_model, voxel_size=0.13).save(tmp_path / "m")  # rewritten in place
    again = model_for_inference(str(tmp_path / "m"), None)
    assert again is not first and again.config.voxel_size == 0.13
    model = lr.LAHNet(**tiny_model)
    assert model_for_inference(model, None) is model
    with pytest.raises(ValueError, match="not found"):
        model_for_inference(str(tmp_path / "gone"), None)


def test_register_cli_json(tmp_path: Path, capsys, tiny_model) -> None:
    import torch

    from lahnet_rs.cli import main
    from lahnet_rs.io import write_points

    room = lr.data.synthetic_room(20_000, seed=4)
    write_points(tmp_path / "a.ply", room)
    write_points(tmp_path / "b.pcd", room + 0.02)
    torch.manual_seed(0)
    lr.LAHNet(**tiny_model).save(tmp_path / "m")
    args = [
        "register",
        str(tmp_path / "a.ply"),
        str(tmp_path / "b.pcd"),
        "--weights",
        str(tmp_path / "m"),
        "--voxel-size",
        "0.08",
        "--num-points",
        "400",
    ]
    assert main([*args, "--json", "--out", str(tmp_path / "t.txt")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert np.asarray(out["transform"]).shape == (4, 4)
    np.testing.assert_allclose(np.loadtxt(tmp_path / "t.txt"), out["transform"], atol=1e-9)
    assert main([*args, "--save-transformed", str(tmp_path / "moved.ply")]) == 0
    printed = capsys.readouterr().out
    assert "transform (source -> target)" in printed and "about the levelled up" in printed
    assert main([*args, "--level", "axis"]) == 0
    assert "about the y axis" in capsys.readouterr().out
    moved = lr.read_points(tmp_path / "moved.ply")
    t = np.asarray(out["transform"])
    np.testing.assert_allclose(moved, room @ t[:3, :3].T + t[:3, 3], atol=1e-4)
    assert main(["register", str(tmp_path / "a.ply"), str(tmp_path / "missing.ply")]) == 2
    assert main([*args, "--one-sided", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reversed"] is False
    assert main([*args, "--grids", "2", "--json"]) == 0  # features over two voxel grids
    assert np.asarray(json.loads(capsys.readouterr().out)["transform"]).shape == (4, 4)
    with pytest.raises(SystemExit):
        main([*args, "--grids", "3"])


def test_two_sided_judge_prefers_the_tighter_fit(real_pairs) -> None:
    """The judge keeps the direction whose ICP-refined inliers fit tighter: the ground truth
    beats a pose 30 degrees and 0.4 m off, whichever side holds it."""
    from types import SimpleNamespace

    from lahnet_rs.pipeline import two_sided_judge

    p = real_pairs[0]
    s, t = lr.voxel_downsample(p.source, 0.05), lr.voxel_downsample(p.target, 0.05)
    off = np.eye(4)
    c, sn = np.cos(np.pi / 6), np.sin(np.pi / 6)
    off[:3, :3] = [[c, 0, sn], [0, 1, 0], [-sn, 0, c]]
    off[:3, 3] = [0.4, 0.0, 0.0]
    right, wrong = p.transform, off @ p.transform
    as_reg = lambda m: SimpleNamespace(transform=m)  # noqa: E731 (the judge reads .transform)
    inv = np.linalg.inv
    assert not two_sided_judge(as_reg(right), s, t, as_reg(inv(wrong)), t, s, 0.1)
    assert two_sided_judge(as_reg(wrong), s, t, as_reg(inv(right)), t, s, 0.1)
    far = np.eye(4)
    far[:3, 3] = 100.0  # no target point within reach: that side cannot win
    assert not two_sided_judge(as_reg(right), s, t, as_reg(far), t, s, 0.1)
    assert two_sided_judge(as_reg(far), s, t, as_reg(inv(right)), t, s, 0.1)


def test_two_sided_register_reports_the_forward_sense(real_pairs, monkeypatch) -> None:
    """When the backward run is kept, the registration still maps source onto target: its
    transform, its estimator result and its correspondences (source, target) agree."""
    import lahnet_rs.pipeline as pl

    monkeypatch.setattr(pl, "CONFIDENT_FORWARD", 2.0)  # search backwards whatever the forward
    p = real_pairs[0]
    one = lr.register(p.source, p.target, shortcut=False, two_sided=False)
    assert not one.reversed and "two_sided" not in one.timings
    monkeypatch.setattr(pl, "two_sided_judge", lambda *a: False)
    kept = lr.register(p.source, p.target, shortcut=False)
    np.testing.assert_array_equal(kept.transform, one.transform)
    assert not kept.reversed and "two_sided" in kept.timings
    monkeypatch.setattr(pl, "two_sided_judge", lambda *a: True)
    back = lr.register(p.source, p.target, shortcut=False)
    assert back.reversed and back.to_json()["reversed"] is True
    assert rre(back.transform, p.transform) < 5 and rte(back.transform, p.transform) < 0.1
    np.testing.assert_allclose(back.ransac.transform, back.transform)
    src = back.source_points[back.correspondences[:, 0]]
    tgt = back.target_points[back.correspondences[:, 1]]
    tr = back.transform
    resid = np.linalg.norm(src @ tr[:3, :3].T + tr[:3, 3] - tgt, axis=1)
    assert back.num_inliers > 50 and (resid[back.ransac.inliers] < 0.1 + 1e-4).all()
    # the source samples come from the source cloud
    d, _ = lr.knn(lr.voxel_downsample(p.source, 0.0125), back.source_points[:200], 1)
    assert d.max() < 0.05
    with pytest.raises(TypeError, match="two_sided"):
        lr.register(p.source, p.target, two_sided="yes")
