"""Up-direction estimate (lahnet_rs.up) that levels clouds before the yaw search."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark
from lahnet_rs.up import estimate_up, leveling


def _rx(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a), -1, 1))))


def test_leveling_turns_up_onto_the_axis():
    rng = np.random.default_rng(0)
    ups = [rng.normal(size=3) for _ in range(20)] + [np.array([0, 1.0, 0]), np.array([0, -1, 0])]
    for axis in (1, 2):
        e = np.eye(3)[axis]
        for u in ups:
            r = leveling(u, axis)
            np.testing.assert_allclose(r @ (u / np.linalg.norm(u)), e, atol=1e-12)
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(r), 1.0)
    # the smallest rotation: a vector normal to both u and the axis stays put
    u = np.array([0, np.cos(0.3), np.sin(0.3)])
    np.testing.assert_allclose(leveling(u) @ [1.0, 0, 0], [1.0, 0, 0], atol=1e-12)


def _numpy_normals(p: np.ndarray, k: int, flatness: float) -> np.ndarray:
    """The plain numpy reference of ``lr.planar_normals`` (what up.py ran before)."""
    _, idx = lr.knn(p, p, k)
    nb = p[idx].astype(np.float64)
    nb -= nb.mean(1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    flat = w[:, 0] <= flatness * np.maximum(w.sum(1), 1e-30)
    return v[flat, :, 0]


def test_planar_normals_equal_the_numpy_reference():
    """A furnished room at 5 cm: the same planar points, in order, and the same normals up
    to sign; the same for any thread count. Bad arguments raise."""
    room = lr.voxel_downsample(lr.data.synthetic_room(40_000, seed=3), 0.05)
    for k, flatness in ((16, 0.05), (8, 0.01)):
        ref = _numpy_normals(room, k, flatness)
        with lr.num_threads(1):
            one = lr.planar_normals(room, k, flatness)
        got = lr.planar_normals(room, k, flatness)
        assert 0 < len(ref) < len(room) and got.shape == ref.shape and got.dtype == np.float64
        np.testing.assert_array_equal(one, got)
        off = np.minimum(np.abs(got - ref).max(1), np.abs(got + ref).max(1))
        assert off.max() < 1e-9
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    for bad, err in (
        ({"k": 0}, ValueError),
        ({"k": len(room) + 1}, ValueError),
        ({"flatness": -0.1}, ValueError),
        ({"flatness": "a"}, TypeError),
    ):
        with pytest.raises(err, match=next(iter(bad))):
            lr.planar_normals(room, **bad)
    with pytest.raises(ValueError):
        lr.planar_normals(np.full((20, 3), np.nan, np.float32))


def test_estimate_up_follows_a_tilted_floor():
    """A furnished room (floor, walls, boxes) tilted by 30° and 40°: the estimate is the
    tilted z axis within a degree, starting from the nominal axis."""
    room = lr.data.synthetic_room(40_000, seed=3)
    for deg in (30.0, 40.0):
        tilt = _rx(deg)
        up = estimate_up((room @ tilt.T).astype(np.float32), 0.05, axis=2)
        assert up.estimated and up.support > 500
        assert _angle(up.direction, tilt[:, 2]) < 1.0
        assert up.direction @ [0, 0, 1.0] > 0  # in the nominal axis's hemisphere


def test_estimate_up_falls_back_to_the_axis_without_horizontal_planes():
    """A vertical cylinder has no horizontal surface: too little support, so the nominal
    axis is returned and flagged as not estimated; so is a cloud of a few points."""
    t = np.random.default_rng(1).uniform(0, 2 * np.pi, 20_000)
    h = np.random.default_rng(2).uniform(-1, 1, 20_000)
    tube = np.stack([np.cos(t), h, np.sin(t)], 1).astype(np.float32)  # axis along y
    up = estimate_up(tube, 0.05, axis=1)
    assert not up.estimated and up.support < 30
    np.testing.assert_array_equal(up.direction, [0, 1.0, 0])
    few = estimate_up(np.zeros((5, 3), np.float32), 0.05)
    assert not few.estimated and few.support == 0


def test_estimate_up_rejects_bad_input():
    pts = np.zeros((100, 3), np.float32)
    with pytest.raises(ValueError, match="voxel_size"):
        estimate_up(pts, 0.0)
    with pytest.raises(ValueError, match="up_axis"):
        estimate_up(pts, 0.05, axis=3)
    with pytest.raises(ValueError):
        estimate_up(np.zeros((100, 2)), 0.05)
    with pytest.raises(ValueError):
        estimate_up(np.full((100, 3), np.nan), 0.05)


def test_real_fragments_agree_on_up_under_the_ground_truth(real_dir: Path):
    """Real redkitchen fragments from a handheld camera: under the ground-truth alignment
    the two estimated up directions agree within 2° on every bundled pair (0.5° when this
    was written), while the cameras' y axes differ by 4 to 11°."""
    for p in ThreeDMatchBenchmark(real_dir.parent, missing="skip"):
        us, ut = estimate_up(p.source, 0.05), estimate_up(p.target, 0.05)
        assert us.estimated and ut.estimated
        r = p.transform[:3, :3]
        assert _angle(r @ us.direction, ut.direction) < 2.0
