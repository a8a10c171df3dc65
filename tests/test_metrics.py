"""Metrics against hand-computed values and the real gt.log / gt.info files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs import metrics


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def test_rre_rte_by_hand():
    t = rot_z(np.radians(30))
    t[:3, 3] = [1, 2, 2]
    assert metrics.rre(t, np.eye(4)) == pytest.approx(30)
    assert metrics.rre(np.eye(4), np.eye(4)) == 0.0
    assert metrics.rte(t, np.eye(4)) == pytest.approx(3.0)
    assert metrics.kitti_success(t, t) and not metrics.kitti_success(t, np.eye(4))


def test_inlier_ratio_and_fmr():
    src = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], np.float32)
    gt = np.eye(4)
    gt[:3, 3] = [0.0, 0.0, 1.0]
    tgt = src + np.array([0.0, 0.0, 1.0], np.float32)
    tgt[1] += [0.05, 0, 0]  # still within 0.1
    tgt[2] += [0.2, 0, 0]  # out
    corr = np.array([[0, 0], [1, 1], [2, 2], [3, 0]])
    assert metrics.inlier_ratio(src, tgt, corr, gt) == pytest.approx(0.5)
    assert metrics.feature_match_recall([0.5, 0.05, 0.049, 0.0]) == pytest.approx(0.5)


def test_quaternion_convention():
    q = metrics.quaternion(rot_z(np.pi / 2))
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)
    q = metrics.quaternion(rot_z(np.radians(270)))  # w >= 0 picks the -90 degree quaternion
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, -np.sin(np.pi / 4)], atol=1e-12)


def gt_with_info(bench_dir: Path, benchmark: str, scene: str):
    d = bench_dir / benchmark / scene
    logs, infos = lr.read_gt_log(d / "gt.log"), lr.read_gt_info(d / "gt.info")
    return logs, {(r.i, r.j): r.matrix for r in infos}


def test_3dmatch_rmse_on_real_gt_info(bench_dir):
    logs, infos = gt_with_info(bench_dir, "3DMatch", "7-scenes-redkitchen")
    rec = logs[0]
    info = infos[(rec.i, rec.j)]
    assert metrics.rmse_3dmatch(rec.matrix, rec.matrix, info) == pytest.approx(0, abs=1e-7)
    # A translation d applied in the source frame: er = [d, 0, 0, 0, 0, 0], p = d^2.
    shift = np.eye(4)
    shift[:3, 3] = [0.1, 0, 0]
    assert metrics.rmse_3dmatch(rec.matrix @ shift, rec.matrix, info) == pytest.approx(0.1)
    # A rotation by a about z: er = [0, 0, 0, 0, 0, sin(a/2)], p = sin^2(a/2) S66 / S11.
    a = np.radians(5)
    p = metrics.registration_error_3dmatch(rec.matrix @ rot_z(a), rec.matrix, info)
    assert p == pytest.approx(np.sin(a / 2) ** 2 * info[5, 5] / info[0, 0], rel=1e-9)


def test_registration_recall_filter_and_scene_mean():
    scenes = ["a", "a", "a", "b", "b"]
    i, j = [0, 0, 0, 1, 2], [1, 2, 3, 5, 3]
    rmse = [9.0, 0.1, 0.3, 0.2, 9.0]  # (0,1) and (2,3) are consecutive: not counted
    recall, per_scene = metrics.registration_recall(scenes, i, j, rmse)
    assert per_scene == {"a": 0.5, "b": 1.0} and recall == pytest.approx(0.75)


@pytest.mark.parametrize(
    ("benchmark", "total", "redkitchen"), [("3DMatch", 1623, 506), ("3DLoMatch", 1781, 525)]
)
def test_real_benchmark_files(bench_dir, benchmark, total, redkitchen):
    root = bench_dir / benchmark
    counts = {d.name: len(lr.read_gt_log(d / "gt.log")) for d in sorted(root.iterdir())}
    assert sum(counts.values()) == total and counts["7-scenes-redkitchen"] == redkitchen
    for scene in counts:
        logs, infos = gt_with_info(bench_dir, benchmark, scene)
        assert {(r.i, r.j) for r in logs} == set(infos)
        for r in logs:
            assert r.source == r.j and r.target == r.i
            np.testing.assert_allclose(r.matrix[3], [0, 0, 0, 1])
            # rotations as printed in the files are orthonormal to ~1e-4
            np.testing.assert_allclose(r.matrix[:3, :3] @ r.matrix[:3, :3].T, np.eye(3), atol=1e-3)


def test_gt_log_round_trip_and_errors(tmp_path: Path):
    recs = [lr.gtlog.GtRecord(0, 2, 60, rot_z(0.3)), lr.gtlog.GtRecord(1, 5, 60, np.eye(4))]
    lr.gtlog.write_gt_log(tmp_path / "x.log", recs)
    back = lr.read_gt_log(tmp_path / "x.log")
    assert [(r.i, r.j, r.n) for r in back] == [(0, 2, 60), (1, 5, 60)]
    np.testing.assert_allclose(back[0].matrix, recs[0].matrix, atol=1e-9)
    (tmp_path / "bad.log").write_text("0 1 60\n1 0 0 0\n0 1 0 0\n")
    with pytest.raises(ValueError, match=r"bad\.log"):
        lr.read_gt_log(tmp_path / "bad.log")
