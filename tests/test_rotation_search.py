"""Test-time rotation search (lahnet_rs.rotation_search) and its use in register/evaluate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark
from lahnet_rs.metrics import rre, rte
from lahnet_rs.rotation_search import _rival, _to_score, search, yaw_rotations


def test_yaw_rotations_are_proper_and_evenly_spaced():
    for axis in (0, 1, 2):
        r = yaw_rotations(12, axis)
        assert r.shape == (12, 3, 3) and np.allclose(r[0], np.eye(3))
        np.testing.assert_allclose(
            r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(r), 1.0)
        np.testing.assert_allclose(r[:, axis, axis], 1.0)  # the axis stays put
        t = np.eye(4)
        angles = []
        for m in r:
            t[:3, :3] = m
            angles.append(rre(t, np.eye(4)))
        np.testing.assert_allclose(
            angles, [min(30 * k, 360 - 30 * k) for k in range(12)], atol=1e-6
        )
    with pytest.raises(ValueError, match="rotation_search"):
        yaw_rotations(0)
    with pytest.raises(ValueError, match="up_axis"):
        yaw_rotations(4, axis=3)


def test_a_clear_coarse_winner_spares_the_far_candidates(monkeypatch):
    import lahnet_rs.rotation_search as rs

    clear = [5, 40, 100, 45, 10, 9, 49, 3, 0, 2, 1, 4]
    assert _to_score(clear) == [2]  # the default: the winner alone
    monkeypatch.setattr(rs, "DECIDED_NEIGHBOURS", 1)
    assert _to_score(clear) == [1, 2, 3]
    assert _to_score([90] + [0] * 10 + [80]) == [0, 1, 11]  # neighbours wrap around
    assert _to_score([5, 40, 100, 45, 10, 9, 51, 3, 0, 2, 1, 4]) == list(range(12))  # 51 > 50
    assert _to_score([0, 19, 0, 0, 0, 0]) == list(range(6))  # too few inliers to trust
    assert _to_score([3, 30, 4]) == [0, 1, 2]


def test_the_rival_is_the_best_candidate_beyond_the_winners_neighbours():
    assert _rival([10, 50, 40, 5, 30, 0], 1) == 4  # 0 and 2 are the winner's neighbours
    assert _rival([30, 50, 40, 0, 0, 0], 1) is None  # nothing far scored
    assert _rival([9, 0, 0, 9, 9, 0], 0) == 3  # ties: the lowest index


def test_one_step_is_plain_extraction(tiny_model):
    model = lr.LAHNet(**tiny_model).eval()
    room = lr.data.synthetic_room(20_000, seed=5)
    a, b = room[room[:, 0] < 3], room[room[:, 0] > 1]
    want = lr.extract_features(model, a, b, voxel_size=0.1)
    got = search(model, a, b, voxel_size=0.1, steps=1)
    assert got.index == 0 and got.scores == [0]
    for w, g in zip(
        want, (got.src_points, got.src_features, got.tgt_points, got.tgt_features), strict=True
    ):
        np.testing.assert_allclose(g, w, atol=1e-5)


@pytest.fixture(scope="module")
def real_pair(real_dir: Path):
    return next(iter(ThreeDMatchBenchmark(real_dir.parent, missing="skip")))


def test_search_undoes_a_large_yaw_on_a_real_pair(real_pair):
    """The source turned 150° about the camera's y axis: the search picks a candidate that
    turns it back (its matches agree far better than the unturned source's) and registers."""
    p = real_pair
    turn = np.eye(4)
    turn[:3, :3] = yaw_rotations(12)[5]  # 150°
    src = (p.source @ turn[:3, :3].T).astype(np.float32)
    truth = p.transform @ np.linalg.inv(turn)
    found = lr.register(src, p.target)  # the default: 12 candidates
    assert rre(found.transform, truth) < 5 and rte(found.transform, truth) < 0.1
    assert found.search_yaw in (180.0, 210.0, 240.0) and len(found.search_scores) == 12
    assert found.to_json()["search_yaw_deg"] == found.search_yaw
    assert lr.register(src, p.target, rotation_search=1).search_yaw is None
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    r = search(model, src, p.target, voxel_size=0.05)
    assert r.index in (6, 7, 8)  # within 30° of 210° = -150°, which turns the source back
    assert r.scores[r.index] == max(r.scores) > 2 * r.scores[0] and len(r.scores) == 12
    # RANSAC on mutual matches as the full score agrees; sc2 over every nearest feature
    # counts more inliers on this well-overlapping pair
    rr = search(model, src, p.target, voxel_size=0.05, scorer="ransac")
    assert rr.index in (6, 7, 8) and rr.coarse_scores == r.coarse_scores
    assert max(r.scores) > max(rr.scores) > 0
    with pytest.raises(ValueError, match="scorer"):
        search(model, src, p.target, voxel_size=0.05, scorer="mac")
    with pytest.raises(ValueError, match="scorer"):
        lr.register(src, p.target, search_scorer="mac")
    # the chosen voxels are reported in the source's own frame: they are points of src
    from scipy.spatial import cKDTree

    d, _ = cKDTree(src).query(r.src_points)
    assert d.max() < 1e-5


def test_the_shortcut_keeps_an_unturned_source_that_already_agrees(real_pair):
    """The real pair as recorded (a few degrees apart): the unturned source's matches are
    mostly sc2 inliers, so nothing else is described and its estimate is the answer. The
    same source turned 150° agrees too little; the search then runs as without the
    shortcut, on the target described once."""
    import lahnet_rs.rotation_search as rs

    p = real_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    plain = search(model, p.source, p.target, voxel_size=0.05, reorient=0)
    assert plain.shortcut and len(plain.scores) == 1 and np.allclose(plain.rotation, np.eye(3))
    s = plain.scored
    assert s.count >= rs.SHORTCUT_RATIO * len(s.correspondences) and s.count == plain.scores[0]
    assert rre(_homog(s.transform[:3, :3]), p.transform) < 5
    quick = search(model, p.source, p.target, voxel_size=0.05)  # no re-orientation after it
    assert quick.shortcut and quick.scores == plain.scores and quick.reorient_scores == [[]]
    est = _homog(quick.scored.transform[:3, :3] @ quick.rotation)  # source -> target
    assert rre(est, p.transform) < 5
    full = search(model, p.source, p.target, voxel_size=0.05, shortcut=False)
    assert not full.shortcut and len(full.scores) == 12
    assert min(30 * full.index, 360 - 30 * full.index) <= 30  # the search agrees: no turn
    reg = lr.register(p.source, p.target)
    assert reg.search_shortcut and reg.to_json()["search_shortcut"] and reg.search_yaw is None
    assert rre(reg.transform, p.transform) < 5 and rte(reg.transform, p.transform) < 0.1
    slow = lr.register(p.source, p.target, shortcut=False)
    assert not slow.search_shortcut and len(slow.search_scores) == 12
    turned = (p.source @ yaw_rotations(12)[5].T).astype(np.float32)
    on = search(model, turned, p.target, voxel_size=0.05, reorient=0)
    off = search(model, turned, p.target, voxel_size=0.05, reorient=0, shortcut=False)
    assert not on.shortcut and on.index == off.index and on.coarse_scores == off.coarse_scores
    np.testing.assert_allclose(on.tgt_features, off.tgt_features, atol=1e-5)
    with pytest.raises(TypeError, match="shortcut"):
        search(model, p.source, p.target, voxel_size=0.05, shortcut=1)
    with pytest.raises(TypeError, match="shortcut"):
        lr.register(p.source, p.target, shortcut="yes")


def test_registers_shortcut_stops_after_a_confident_sample(real_pair):
    """register's shortcut runs sc2 on 1000 of its matches first: on the real pair a fifth
    of them are inliers, so that estimate, refitted on all the matches, is the answer; it
    agrees with the full estimator's. ``sc2_sample=0`` runs the full estimator."""
    from lahnet_rs.rotation_search import REGISTER_SC2_SAMPLE, SAMPLE_SHARE

    p = real_pair
    quick = lr.register(p.source, p.target, two_sided=False)
    exact = lr.register(p.source, p.target, two_sided=False, sc2_sample=0)
    assert quick.search_shortcut and exact.search_shortcut
    assert quick.ransac.sampled and not exact.ransac.sampled
    n = len(quick.correspondences)
    assert n >= 2 * REGISTER_SC2_SAMPLE and len(quick.ransac.inliers) == n
    assert len(quick.ransac.seeds) <= np.ceil(0.2 * REGISTER_SC2_SAMPLE)  # the sample's seeds
    assert quick.ransac.inliers.sum() >= SAMPLE_SHARE * REGISTER_SC2_SAMPLE
    assert abs(int(quick.ransac.inliers.sum()) - int(exact.ransac.inliers.sum())) <= 0.02 * n
    assert rre(quick.transform, exact.transform) < 0.5
    assert np.linalg.norm(quick.transform[:3, 3] - exact.transform[:3, 3]) < 0.01
    assert rre(quick.transform, p.transform) < 5 and rte(quick.transform, p.transform) < 0.1
    for bad, err in ((-1, ValueError), (1.5, TypeError)):
        with pytest.raises(err, match="sc2_sample"):
            lr.register(p.source, p.target, sc2_sample=bad)


def test_the_shortcuts_sample_decides_on_a_turned_pair(real_pair):
    """On the real pair turned by 150° the shortcut's sample is short of a fifth inliers:
    its winner, refitted on all the matches, is still what the shortcut judges (no full
    estimator after it), and the answer is the full estimator's no. Unturned, both say yes."""
    import lahnet_rs.rotation_search as rs

    p = real_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    turned = (p.source @ yaw_rotations(12)[5].T).astype(np.float32)
    for source, yes in ((turned, False), (p.source, True)):
        src, tgt, ti = rs._prepare(source, p.target, 0.05, 5000, 0)
        out = {}
        for sample in (rs.REGISTER_SC2_SAMPLE, 0):
            out[sample] = rs._shortcut(model, src, tgt, 0.05, ti, 5000, 0.1, 0, sample)
        (quick, quick_yes, tp, _), (full, full_yes, *_) = out[rs.REGISTER_SC2_SAMPLE], out[0]
        q = quick.scored
        n = len(q.correspondences)
        assert n >= 2 * rs.REGISTER_SC2_SAMPLE and len(q.result.inliers) == n
        assert q.result.sampled and not full.scored.result.sampled
        assert quick_yes == full_yes == yes
        # a pass that stops at SAMPLE_SHARE stops (yes) or hands over to the full run (no)
        pts = (quick.sp[q.source_index], tp[q.target_index], q.correspondences)
        stopping = lr.sc2(*pts, distance=0.1, **rs.sampled_pass(rs.REGISTER_SC2_SAMPLE))
        assert stopping.sampled == yes


def test_the_cli_reports_the_shortcut_and_can_switch_it_off(real_pair, tmp_path, capsys):
    from lahnet_rs.cli import main

    np.save(tmp_path / "s.npy", real_pair.source)
    np.save(tmp_path / "t.npy", real_pair.target)
    args = ["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy")]
    assert main(args) == 0
    assert "rotation search: not needed" in capsys.readouterr().out
    assert main([*args, "--no-shortcut", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["search_shortcut"] is False and len(out["search_scores"]) == 12
    # the staged search's first stage stopped; its estimate came from sc2's sampled pass
    assert out["search_early"] is True and out["sc2_sampled"] is True
    assert main([*args, "--no-shortcut", "--json", "--sc2-sample", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["sc2_sampled"] is False  # full sc2 runs
    assert main([*args, "--one-sided", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sc2_sampled"] is True
    assert main([*args, "--one-sided", "--json", "--sc2-sample", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["sc2_sampled"] is False
    assert main([*args, "--sc2-sample", "-1"]) == 2
    assert "sc2_sample" in capsys.readouterr().err


def test_register_answers_with_the_searchs_own_sc2_estimate(real_pair):
    """With register's defaults (sc2 on every nearest feature of 5000 voxels, what the
    search scores with) the kept candidate's estimate is the answer, without matching
    again; its correspondences index the returned points in the source's own frame.
    Anything else register is asked for is estimated anew. (One-sided: the two-sided
    default adds the reverse direction's run, tested in test_pipeline.py.)"""
    p = real_pair
    turn = np.eye(4)
    turn[:3, :3] = yaw_rotations(12)[5]
    src = (p.source @ turn[:3, :3].T).astype(np.float32)
    truth = p.transform @ np.linalg.inv(turn)
    reg = lr.register(src, p.target, two_sided=False)
    assert set(reg.timings) == {"features", "total"}
    assert rre(reg.transform, truth) < 5 and rte(reg.transform, truth) < 0.1
    c = reg.correspondences
    moved = reg.source_points[c[:, 0]] @ reg.transform[:3, :3].T + reg.transform[:3, 3]
    near = np.linalg.norm(moved - reg.target_points[c[:, 1]], axis=1) < 0.1
    assert reg.num_inliers > 100 and np.mean(near == reg.ransac.inliers) > 0.99
    again = lr.register(src, p.target, ransac={"distance": 0.1}, two_sided=False)
    assert "matching" in again.timings and rre(again.transform, reg.transform) < 2
    both = lr.register(src, p.target)  # two-sided: this confident forward estimate is kept
    assert not both.backward_searched and rre(both.transform, truth) < 5


def test_reorient_turns_the_source_into_the_targets_orientation(real_pair, monkeypatch):
    """The source turned 150° about y and tilted 25° about x, which no yaw candidate
    undoes: the search keeps the nearest yaw, and one re-orientation describes the source
    turned by that candidate's estimated full rotation, which is the true one within a few
    degrees and agrees far better than any yaw candidate. Voxels stay in the source's frame.
    The yaws are about the fixed axis here (``level=False``): this fragment's camera is
    already pitched 31°, and 25° more puts gravity beyond the up estimate's 45° reach
    (lahnet_rs.up), where it would level by a wall. Scores are RANSAC's on mutual matches,
    as the score ratios below were set for."""
    fixed = {"level": False, "scorer": "ransac"}
    p = real_pair
    c, s = np.cos(np.radians(25)), np.sin(np.radians(25))
    turn = yaw_rotations(12)[5] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    src = (p.source @ turn.T).astype(np.float32)
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    plain = search(model, src, p.target, voxel_size=0.05, reorient=0, **fixed)
    assert all(h == [] for h in plain.reorient_scores) and plain.index in (6, 7, 8)
    np.testing.assert_allclose(plain.rotation, yaw_rotations(12)[plain.index])
    r = search(model, src, p.target, voxel_size=0.05, **fixed)  # the default: one round
    assert r.scores == plain.scores and r.coarse_scores == plain.coarse_scores
    assert r.reorient_scores[0][0] > 1.5 * max(r.scores)  # the winner's, first
    assert {k for k, v in enumerate(r.scores) if v > 0} <= set(_to_score(r.coarse_scores))
    found, truth = np.eye(4), np.eye(4)
    found[:3, :3], truth[:3, :3] = r.rotation, p.transform[:3, :3] @ turn.T
    assert rre(found, truth) < 5
    from scipy.spatial import cKDTree

    d, _ = cKDTree(src).query(r.src_points)
    assert d.max() < 1e-5
    # An undecided coarse stage (forced here) scores every candidate and re-orients the
    # best far rival as well; whichever copy is kept, it is in the true orientation.
    import lahnet_rs.rotation_search as rs

    monkeypatch.setattr(rs, "CONFIDENT_INLIERS", 10**9)
    both = search(model, src, p.target, voxel_size=0.05, **fixed)
    assert all(v > 0 for v in both.scores) and len(both.reorient_scores) == 2
    found[:3, :3] = both.rotation
    assert rre(found, truth) < 5
    monkeypatch.undo()
    reg = lr.register(src, p.target, level=False, search_scorer="ransac")
    want = p.transform @ np.linalg.inv(np.block([[turn, np.zeros((3, 1))], [0, 0, 0, 1]]))
    assert rre(reg.transform, want) < 5 and rte(reg.transform, want) < 0.1
    with pytest.raises(ValueError, match="reorient"):
        search(model, src, p.target, voxel_size=0.05, reorient=-1)


def test_levelling_takes_a_camera_pitch_out_of_the_candidates(real_pair):
    """The source turned 150° about y and pitched -40° about x: no yaw about the fixed axis
    comes within 30° of the truth, but the yaws about the two clouds' estimated up
    directions do, before any re-orientation; register then recovers the pose."""
    p = real_pair
    c, s = np.cos(np.radians(-40)), np.sin(np.radians(-40))
    turn = yaw_rotations(12)[5] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    src = (p.source @ turn.T).astype(np.float32)
    truth = np.eye(4)
    truth[:3, :3] = p.transform[:3, :3] @ turn.T
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    flat = search(model, src, p.target, voxel_size=0.05, reorient=0, level=False)
    assert flat.ups is None
    best_flat = min(rre(_homog(r), truth) for r in yaw_rotations(12))
    assert best_flat > 30
    lev = search(model, src, p.target, voxel_size=0.05, reorient=0)
    assert lev.ups is not None and all(u.estimated for u in lev.ups)
    assert rre(_homog(lev.rotation), truth) < 20
    assert max(lev.scores) > 1.5 * max(flat.scores)
    reg = lr.register(src, p.target)
    want = p.transform @ np.linalg.inv(_homog(turn))
    assert rre(reg.transform, want) < 5 and rte(reg.transform, want) < 0.1
    with pytest.raises(TypeError, match="level"):
        search(model, src, p.target, voxel_size=0.05, level="yes")


def _homog(r: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = r
    return t


def test_with_an_interaction_transformer_each_copy_meets_its_own_target(tiny_model):
    """The target's features depend on its IT partner: every copy is matched with the
    target as described beside that copy, as one pair would be."""
    from lahnet_rs.rotation_search import _features

    torch.manual_seed(0)
    cfg = {**tiny_model, "group_transformer": True, "interaction_transformer": True}
    model = lr.LAHNet(**cfg, zero_init_residual=False, it_partner="cosine").eval()
    room = lr.data.synthetic_room(20_000, seed=5)
    a, b = room[room[:, 0] < 3], room[room[:, 0] > 1]
    copies = [(a @ r.T).astype(np.float32) for r in yaw_rotations(3)]
    pts, feats, tp, tfs = _features(model, copies, b, 0.1)
    assert len(tfs) == 3
    for c, p, f, tf in zip(copies, pts, feats, tfs, strict=True):
        wp, wf, wtp, wtf = lr.extract_features(model, c, b, voxel_size=0.1)
        np.testing.assert_allclose(p, wp)
        np.testing.assert_allclose(tp, wtp)
        np.testing.assert_allclose(f, wf, atol=1e-5)
        np.testing.assert_allclose(tf, wtf, atol=1e-5)
    assert not np.allclose(tfs[0], tfs[1], atol=1e-4)  # partners differ per copy


def test_the_backward_search_reuses_the_forward_ones_descriptions(real_pair, monkeypatch):
    """Two-sided register's backward search takes the forward search's descriptions of the
    unturned clouds and their up estimates (roles swapped): the same result as describing
    and levelling again. Descriptions of other voxels are not taken."""
    import lahnet_rs.rotation_search as rs

    p = real_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    turned = (p.source @ yaw_rotations(12)[5].T).astype(np.float32)
    fwd = search(model, turned, p.target, voxel_size=0.05, sc2_sample=1000)
    assert not fwd.shortcut and all(d is not None and d.up is not None for d in fwd.described)
    fresh = search(model, p.target, turned, voxel_size=0.05, sc2_sample=1000)
    calls = []
    spy = rs._features
    monkeypatch.setattr(rs, "_features", lambda *a, **k: calls.append(len(a[1])) or spy(*a, **k))
    back = search(
        model, p.target, turned, voxel_size=0.05, sc2_sample=1000, known=fwd.described[::-1]
    )
    # the yaw copies first (the staged search's first stage): the unturned pair was not
    # described again
    first = rs._prior_first(12, back.prior)
    assert calls[0] == (12 if first is None else len(first))
    assert back.scores == fresh.scores and back.coarse_scores == fresh.coarse_scores
    for a, b in [
        (back.src_points, fresh.src_points),
        (back.src_features, fresh.src_features),
        (back.tgt_features, fresh.tgt_features),
        (back.scored.transform, fresh.scored.transform),
    ]:
        np.testing.assert_array_equal(a, b)
    # the other cloud's description: its voxels differ, so it is ignored
    calls.clear()
    other = search(model, p.target, turned, voxel_size=0.05, sc2_sample=1000, known=fwd.described)
    assert calls[0] == 1 and other.scores == fresh.scores
    monkeypatch.setattr(rs, "_features", spy)
    # and through register (backward always searched): the same as without reuse
    import lahnet_rs.pipeline as pl

    monkeypatch.setattr(pl, "CONFIDENT_FORWARD", 1.01)
    reg = lr.register(turned, p.target)
    monkeypatch.setattr(rs, "_matching", lambda cloud, v, known: None)
    again = lr.register(turned, p.target)
    assert reg.backward_searched and again.backward_searched
    np.testing.assert_array_equal(reg.transform, again.transform)
    assert reg.reversed == again.reversed


def test_a_confident_forward_estimate_is_not_searched_backwards(real_pair, monkeypatch):
    """The turned real pair overlaps well: the forward search's estimate has a large share of
    inliers, so two-sided register keeps it without searching the other way."""
    import lahnet_rs.pipeline as pl

    p = real_pair
    turned = (p.source @ yaw_rotations(12)[5].T).astype(np.float32)
    fwd = lr.register(turned, p.target, two_sided=False)
    assert not fwd.search_shortcut and fwd.inlier_ratio >= pl.CONFIDENT_FORWARD
    two = lr.register(turned, p.target)
    assert not two.backward_searched and not two.reversed and "two_sided" not in two.timings
    np.testing.assert_array_equal(two.transform, fwd.transform)
    assert two.to_json()["backward_searched"] is False
    monkeypatch.setattr(pl, "CONFIDENT_FORWARD", fwd.inlier_ratio + 1e-9)
    both = lr.register(turned, p.target)
    assert both.backward_searched and both.to_json()["backward_searched"] is True
