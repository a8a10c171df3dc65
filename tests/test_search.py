"""3D search against scipy's cKDTree, on real fragments."""

from __future__ import annotations

import numpy as np
import pytest

import lahnet_rs as lr

KDTree = pytest.importorskip("scipy.spatial").cKDTree


def gt_pairs(real_dir):
    recs = lr.read_gt_log(real_dir / "gt_pairs.log")
    return [
        (r, real_dir / f"cloud_bin_{r.source}.ply", real_dir / f"cloud_bin_{r.target}.ply")
        for r in recs
    ]


def test_knn_matches_ckdtree(real_cloud, rng):
    pts = lr.voxel_downsample(real_cloud, 0.02)
    queries = pts[rng.choice(len(pts), 2000, replace=False)] + rng.normal(
        scale=0.01, size=(2000, 3)
    )
    d, i = lr.knn(pts, queries, k=4)
    d_ref, i_ref = KDTree(pts.astype(np.float64)).query(queries.astype(np.float32), k=4)
    np.testing.assert_allclose(d, d_ref, atol=1e-6)
    same = np.isclose(d_ref[:, :1], d_ref[:, 1:2])  # a tie for the first place
    np.testing.assert_array_equal(i[~same[:, 0], 0], i_ref[~same[:, 0], 0])


def test_radius_pairs_match_ckdtree(real_dir):
    (rec, src_path, tgt_path), *_ = gt_pairs(real_dir)
    src = lr.voxel_downsample(lr.read_points(src_path), 0.03)
    tgt = lr.voxel_downsample(lr.read_points(tgt_path), 0.03)
    r = 0.0371
    got = lr.radius_pairs(src, tgt, r, transform=rec.matrix)
    moved = (src.astype(np.float64) @ rec.matrix[:3, :3].T + rec.matrix[:3, 3]).astype(np.float32)
    ref = KDTree(tgt).query_ball_point(moved, r)
    expect = np.array([(a, b) for a, bs in enumerate(ref) for b in sorted(bs)])
    assert len(got) > 1000
    np.testing.assert_array_equal(got, expect)


def test_overlap_of_real_pairs_matches_manifest(real_dir):
    # MANIFEST.md: overlap at 5 cm under the GT, all points (scipy cKDTree).
    expected = {(0, 1): 0.835, (0, 4): 0.553, (1, 4): 0.474}
    for rec, src_path, tgt_path in gt_pairs(real_dir):
        src, tgt = lr.read_points(src_path), lr.read_points(tgt_path)
        ratio = lr.overlap_ratio(src, tgt, rec.matrix, 0.05)
        assert abs(ratio - expected[(rec.i, rec.j)]) < 1e-3, (rec.i, rec.j, ratio)
        assert lr.overlap_ratio(src, tgt, np.linalg.inv(rec.matrix), 0.05) < 0.2


def test_bad_search_arguments():
    p = np.zeros((5, 3), np.float32)
    with pytest.raises(ValueError, match="exceeds"):
        lr.knn(p, p, k=6)
    with pytest.raises(ValueError, match="r must be"):
        lr.radius_pairs(p, p, 0)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        lr.overlap_ratio(p, p, np.eye(3), 0.1)
    with pytest.raises(ValueError, match="last row"):
        lr.overlap_ratio(p, p, np.ones((4, 4)), 0.1)
