"""Free-space checks (lahnet_rs.freespace) and the search's and register's use of them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import lahnet_rs as lr
import lahnet_rs.rotation_search as rs
from lahnet_rs.data import ThreeDMatchBenchmark
from lahnet_rs.freespace import RangeImage, least_violating, violations
from lahnet_rs.metrics import rre, rte
from lahnet_rs.pipeline import free_space_judge


def _yaw(deg: float, about: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 turn about the y axis through ``about`` (the origin by default)."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    t = np.eye(4)
    t[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    if about is not None:
        t[:3, 3] = about - t[:3, :3] @ about
    return t


def _room_scan(sensor: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Points on the inside of a 5 x 2.5 x 3 m box room (x, y up, z), as a sensor at
    ``sensor`` records them, in the sensor's frame. The box is convex: every point of its
    surface is seen from inside."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-2.5, -1.25, -1.5]), np.array([2.5, 1.25, 1.5])
    p = rng.uniform(lo, hi, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.where(rng.random(n) < 0.5, lo[axis], hi[axis])
    return (p - sensor).astype(np.float32)


A, B = np.array([-0.6, 0.0, 0.2]), np.array([0.6, 0.1, -0.2])  # the two sensors, in the room


@pytest.fixture(scope="module")
def two_scans():
    """Two scans of one room from sensors 1.2 m apart; ``truth`` maps the first onto the
    second."""
    truth = np.eye(4)
    truth[:3, 3] = A - B
    return _room_scan(A, 30_000, 1), _room_scan(B, 30_000, 2), truth


def test_a_right_alignment_leaves_the_observed_free_space_empty(two_scans):
    src, tgt, truth = two_scans
    right = violations(src, tgt, truth, 0.1)
    assert right < 0.002 * (len(src) + len(tgt))  # grazing floor cells only
    # a room turned by 90° about its centre (-b in the target's frame), or slid 40 cm along
    # a wall, puts walls in the middle of the other sensor's view
    slid = truth.copy()
    slid[:3, 3] += [0.4, 0.0, 0.0]
    for wrong in (_yaw(90, -B) @ truth, slid):
        assert violations(src, tgt, wrong, 0.1) > 20 * max(right, 10)
    # counted both ways: swapping the clouds and inverting the transform counts the same
    assert violations(tgt, src, np.linalg.inv(truth), 0.1) == right
    images = (RangeImage.of(src), RangeImage.of(tgt))
    assert violations(src, tgt, truth, 0.1, images=images) == right


def test_unseen_directions_count_no_free_space():
    wall = np.array([[x, y, 2.0] for x in np.linspace(-1, 1, 41) for y in np.linspace(-1, 1, 41)])
    img = RangeImage.of(wall)
    assert img.in_front(np.array([[0.0, 0.0, 1.0]]), 0.1) == 1  # in front of the wall
    assert img.in_front(np.array([[0.0, 0.0, 2.5]]), 0.1) == 0  # behind it: occluded
    assert img.in_front(np.array([[0.0, 0.0, 1.95]]), 0.1) == 0  # within the margin
    assert img.in_front(np.array([[0.0, 0.0, -1.0]]), 0.1) == 0  # behind the sensor: unseen
    assert img.in_front(np.array([[0.0, 3.0, 0.1]]), 0.1) == 0  # above the wall: unseen


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: RangeImage.of(np.array([[0.0, 0.0, np.nan]])), ValueError, "finite"),
        (lambda: RangeImage.of(np.zeros((4, 2))), ValueError, "shape"),
        (lambda: RangeImage.of(np.zeros((4, 3)), degrees=0), ValueError, "degrees"),
        (lambda: RangeImage.of(np.zeros((4, 3)), degrees=120), ValueError, "degrees"),
        (
            lambda: RangeImage.of(np.zeros((4, 3))).in_front(np.zeros((1, 3)), -1),
            ValueError,
            "margin",
        ),
        (lambda: violations(np.zeros((4, 3)), np.zeros((4, 3)), np.eye(3), 0.1), ValueError, "4x4"),
        (
            lambda: violations(np.zeros((4, 3)), np.zeros((4, 3)), np.full((4, 4), np.inf), 0.1),
            ValueError,
            "4x4",
        ),
        (
            lambda: violations(np.zeros((4, 3), dtype=object), np.zeros((4, 3)), np.eye(4), 0.1),
            TypeError,
            "numeric",
        ),
    ],
)
def test_bad_input_raises(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def _track(count: int, transform: np.ndarray) -> rs._Track:
    scored = rs.Scored(
        count,
        np.arange(3),
        np.arange(3),
        np.zeros((3, 2), int),
        SimpleNamespace(transform=transform),
    )
    return rs._Track(0, np.eye(3), scored, np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4)))


def test_the_search_keeps_the_least_free_space_among_enough_inliers(two_scans):
    src, tgt, truth = two_scans
    slid = truth.copy()
    slid[:3, 3] += [0.4, 0.0, 0.0]
    pool = [_track(100, slid), _track(60, truth), _track(40, truth)]
    kept, v = rs._least_free_space(pool, src, tgt, 0.05, 0.1)
    assert kept is pool[1]  # 60 >= half of 100, and it leaves the free space empty
    sv = lr.voxel_downsample(src, 0.05)
    assert v == violations(sv, tgt, truth, 0.1)
    kept, _ = rs._least_free_space([_track(100, slid), _track(49, truth)], src, tgt, 0.05, 0.1)
    assert np.allclose(kept.scored.transform, slid)  # 49 < 50: not in the running
    kept, v = rs._least_free_space([_track(2, truth)], src, tgt, 0.05, 0.1)
    assert v is None  # no estimate with 3 inliers: nothing to judge


def test_sc2_runner_ups_are_in_the_running(two_scans):
    """A slid estimate whose sc2 runner-up is the truth: the runner-up, with 60 of the 100
    inliers, is kept for the free space it leaves empty."""
    src, tgt, truth = two_scans
    slid = truth.copy()
    slid[:3, 3] += [0.4, 0.0, 0.0]

    def est(t: np.ndarray, n: int, alternatives=()) -> lr.Sc2Result:
        inliers = np.arange(200) < n
        return lr.Sc2Result(t, inliers, 0.01, n / 200, 10, True, alternatives=list(alternatives))

    scored = rs.Scored(100, np.arange(3), np.arange(3), np.zeros((200, 2), int))
    track = _track(100, slid)
    track.scored = replace(scored, result=est(slid, 100, [est(truth, 60)]))
    (alt,) = rs._runner_ups(track)
    assert alt.scored.count == 60 and alt.scored.result.alternatives == []
    assert isinstance(alt.scored.result, lr.Sc2Result)  # register can reuse it
    kept, v = rs._least_free_space([track], src, tgt, 0.05, 0.1)
    np.testing.assert_array_equal(kept.scored.transform, truth)
    assert v == violations(lr.voxel_downsample(src, 0.05), tgt, truth, 0.1)
    too_few = replace(scored, result=est(slid, 100, [est(truth, 40)]))
    track.scored = too_few
    kept, _ = rs._least_free_space([track], src, tgt, 0.05, 0.1)
    np.testing.assert_array_equal(kept.scored.transform, slid)  # 40 < half of 100


def test_a_decided_search_still_scores_the_rivals_in_the_running():
    coarse = [90, 40, 10, 44, 45, 0, 3, 2, 1, 0, 60, 80]
    assert rs._in_the_running(coarse, [0]) == [4, 10, 11]  # >= 45, half of 90; 44 is not
    assert rs._in_the_running(coarse, list(range(12))) == []  # undecided: all scored already
    assert rs._in_the_running([0] * 12, [0]) == list(range(1, 12))


def test_least_violating_applies_the_share_then_the_count(two_scans):
    src, tgt, truth = two_scans
    slid = truth.copy()
    slid[:3, 3] += [0.4, 0.0, 0.0]
    pick = least_violating
    assert pick(src, tgt, [(100, slid), (60, truth)], 0.1, 0.5)[0] == 1
    assert pick(src, tgt, [(100, slid), (40, truth)], 0.1, 0.5)[0] == 0  # 40 < half of 100
    i, v = pick(src, tgt, [(100, truth), (100, truth)], 0.1, 0.5)
    assert i == 0 and v == violations(src, tgt, truth, 0.1)  # ties: the first
    assert pick(src, tgt, [(2, truth)], 0.1, 0.5) == (None, None)
    assert pick(src, tgt, [], 0.1, 0.5) == (None, None)


@pytest.mark.parametrize("right", [60, 40])
def test_evaluates_sc2_row_judges_its_runner_ups_by_free_space(
    two_scans, right, monkeypatch, tmp_path
):
    """sc2's winner a 40 cm slide, its runner-up the truth: with free_space_rivals evaluate's
    sc2 row keeps the truth when it has half the slide's inliers, the slide otherwise."""
    import importlib

    ev = importlib.import_module("lahnet_rs.evaluate")
    ransac_mod = importlib.import_module("lahnet_rs.ransac")  # lr.ransac is the function

    src, tgt, truth = two_scans
    slid = truth.copy()
    slid[:3, 3] += [0.0, 0.0, 0.4]

    def fit(t: np.ndarray, n: int) -> lr.RansacResult:
        return lr.RansacResult(t, np.arange(200) < n, 0.01, n / 200, 1, True)

    asked = []

    def fake_sc2(sp, tp, corr, *, alternatives=0, **kw):
        asked.append(alternatives)
        return lr.Sc2Result(*vars(fit(slid, 100)).values(), alternatives=[fit(truth, right)])

    monkeypatch.setattr(ransac_mod, "sc2", fake_sc2)
    kw = dict(benchmark="3DMatch", data_root=str(tmp_path), estimator="sc2", ransac_distance=0.1)
    cfg = ev.EvalConfig(**kw, method="fpfh", free_space_rivals=True)
    corr = np.zeros((200, 2), np.int64)
    got = ev._judged_sc2(src, tgt, corr, 0.1, None)
    assert asked == [rs.FREE_SPACE_ALTERNATIVES]
    want = truth if right >= 50 else slid
    np.testing.assert_array_equal(got.transform, want)
    assert int(got.inliers.sum()) == (right if right >= 50 else 100)
    assert isinstance(got, lr.Sc2Result)
    assert ev._estimate(cfg, src, tgt, corr, 0).transform.tolist() == want.tolist()


def test_the_two_sided_free_space_judge():
    def reg(n: int, v: int | None):
        return SimpleNamespace(num_inliers=n, search_violations=v)

    assert free_space_judge(reg(100, 500), reg(80, 100))  # enough inliers, less free space
    assert not free_space_judge(reg(100, 500), reg(40, 100))  # backward too few inliers
    assert free_space_judge(reg(40, 100), reg(100, 500))  # forward too few
    assert not free_space_judge(reg(100, 100), reg(100, 100))  # ties: forward
    assert not free_space_judge(reg(100, 100), reg(100, None))


@pytest.fixture(scope="module")
def real_pair(real_dir: Path):
    return next(iter(ThreeDMatchBenchmark(real_dir.parent, missing="skip")))


def test_real_fragments_are_in_their_cameras_frames(real_pair):
    """3DMatch fragments: the ground truth leaves little in the free space, a 90° turn about
    the overlap's centre or a 50 cm slide much more."""
    p = real_pair
    s, t = lr.voxel_downsample(p.source, 0.05), lr.voxel_downsample(p.target, 0.05)
    right = violations(s, t, p.transform, 0.1)
    centre = t.mean(axis=0).astype(np.float64)
    slid = p.transform.copy()
    slid[:3, 3] += [0.5, 0.0, 0.0]
    for wrong in (_yaw(90, centre) @ p.transform, slid):
        assert violations(s, t, wrong, 0.1) > 3 * right


def test_free_space_search_and_register_on_a_real_pair(real_pair, tmp_path, capsys):
    """The source turned 150° about its camera (still in a sensor's frame): the free-space
    search keeps a right candidate, and register with free_space registers it both ways."""
    p = real_pair
    turn = _yaw(150)
    src = (p.source @ turn[:3, :3].T).astype(np.float32)
    truth = p.transform @ np.linalg.inv(turn)
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    r = rs.search(model, src, p.target, voxel_size=0.05, free_space=True)
    assert r.violations is not None and not r.shortcut
    turned = np.eye(4)
    turned[:3, :3] = r.rotation
    assert rre(r.scored.transform @ turned, truth) < 5
    for two_sided in (False, True):
        found = lr.register(src, p.target, model=model, free_space=True, two_sided=two_sided)
        assert rre(found.transform, truth) < 5 and rte(found.transform, truth) < 0.1
        assert found.search_violations is not None
        assert found.to_json()["search_violations"] == found.search_violations
    with pytest.raises(TypeError, match="free_space"):
        lr.register(src, p.target, model=model, free_space="yes")
    from lahnet_rs.cli import main

    np.save(tmp_path / "s.npy", src)
    np.save(tmp_path / "t.npy", p.target)
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--free-space"]) == 0
    assert "free space: the kept estimate puts" in capsys.readouterr().out
    assert (
        main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--free-space-rivals"])
        != 0
    )
    assert "needs free_space=True" in capsys.readouterr().err
    with pytest.raises(TypeError, match="free_space"):
        rs.search(model, src, p.target, voxel_size=0.05, free_space=1)


def test_rivals_widen_the_free_space_pool_on_a_real_pair(real_pair, monkeypatch):
    """With free_space_rivals the search also scores the candidates a clear coarse winner
    spared with half its coarse score, with sc2 runner-ups, and still keeps a right one."""
    p = real_pair
    turn = _yaw(150)
    src = (p.source @ turn[:3, :3].T).astype(np.float32)
    truth = p.transform @ np.linalg.inv(turn)
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    full: list[tuple[int, int]] = []
    score = rs._score

    def spy(*args, **kw):  # records the candidates scored in full and the runner-ups asked for
        if list(args[7][:2]) == [0, 9]:
            full.append((int(args[7][2]), args[9] if len(args) > 9 else 0))
        return score(*args, **kw)

    monkeypatch.setattr(rs, "_score", spy)
    r = rs.search(model, src, p.target, voxel_size=0.05, free_space=True, free_space_rivals=True)
    coarse, decided = r.coarse_scores, rs._to_score(r.coarse_scores)
    assert sorted(k for k, _ in full) == sorted(decided + rs._in_the_running(coarse, decided))
    assert {a for _, a in full} == {rs.FREE_SPACE_ALTERNATIVES}
    turned = np.eye(4)
    turned[:3, :3] = r.rotation
    assert rre(r.scored.transform @ turned, truth) < 5 and r.violations is not None
    full.clear()
    rs.search(model, src, p.target, voxel_size=0.05, free_space=True)
    assert sorted(k for k, _ in full) == decided and {a for _, a in full} == {0}
    monkeypatch.undo()
    with pytest.raises(ValueError, match="free_space=True"):
        rs.search(model, src, p.target, voxel_size=0.05, free_space_rivals=True)
    with pytest.raises(ValueError, match="free_space=True"):
        lr.register(src, p.target, model=model, free_space_rivals=True)
    with pytest.raises(TypeError, match="free_space_rivals"):
        lr.register(src, p.target, model=model, free_space=True, free_space_rivals=1)


def test_free_space_is_evaluates_default_and_registers_option(tmp_path):
    from lahnet_rs.cli import _parser
    from lahnet_rs.evaluate import EvalConfig

    ev = ["evaluate", "--benchmark", "3DMatch", "--data-root", str(tmp_path)]
    assert _parser().parse_args(ev).free_space is True
    assert _parser().parse_args([*ev, "--no-free-space"]).free_space is False
    assert _parser().parse_args(["register", "a.ply", "b.ply"]).free_space is False
    assert _parser().parse_args(["register", "a.ply", "b.ply", "--free-space"]).free_space
    assert EvalConfig(benchmark="3DMatch", data_root=str(tmp_path), method="fpfh").free_space
    with pytest.raises(TypeError, match="free_space"):
        EvalConfig(benchmark="3DMatch", data_root=str(tmp_path), method="fpfh", free_space=1)
    assert not _parser().parse_args(ev).free_space_rivals
    assert _parser().parse_args([*ev, "--free-space-rivals"]).free_space_rivals
    kw = dict(benchmark="3DMatch", data_root=str(tmp_path), method="fpfh")
    assert not EvalConfig(**kw).free_space_rivals  # FPFH: no search, sc2 row as published
    on = dict(benchmark="3DMatch", data_root=str(tmp_path), method="lahnet")
    assert EvalConfig(**on).free_space_rivals is True  # lahnet indoors: on with free space
    assert EvalConfig(**on, free_space=False).free_space_rivals is False
    assert EvalConfig(**on, free_space_rivals=False).free_space_rivals is False
    assert EvalConfig(**{**on, "benchmark": "KITTI"}).free_space_rivals is False
    assert _parser().parse_args([*ev, "--no-free-space-rivals"]).free_space_rivals is False
    assert _parser().parse_args(["register", "a.ply", "b.ply"]).free_space_rivals is False
    with pytest.raises(ValueError, match="free_space"):
        EvalConfig(**kw, free_space=False, free_space_rivals=True)
