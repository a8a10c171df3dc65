"""The wall prior (lahnet_rs.yaw): candidate yaws from two clouds' levelled wall normals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark
from lahnet_rs.metrics import rre, rte
from lahnet_rs.rotation_search import (
    _prior_first,
    confident,
    grid_yaws,
    search,
    unturned,
    yaws_about,
)
from lahnet_rs.up import estimate_up, leveling
from lahnet_rs.yaw import MIN_PEAK_RATIO, MIN_WALLS, prior, wall_histogram, yaw_gap


def _walls(angles_deg: list[float], n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit normals of vertical walls facing ``angles_deg`` (in the x-z plane, y up; either
    sign, 1° of noise), ``n`` per wall, and as many floor normals."""
    out = [np.tile([0.0, 1.0, 0.0], (n, 1))]
    for a in angles_deg:
        t = np.radians(a + rng.normal(0, 1, n))
        side = rng.choice([-1.0, 1.0], n)[:, None]
        out.append(side * np.stack([np.cos(t), np.zeros(n), np.sin(t)], 1))
    return np.concatenate(out)


def test_the_prior_finds_the_yaw_between_two_rooms_walls():
    """A rectangular room's walls (10° and 100°) seen turned by 37° about y: one of the
    four candidates is the yaw; the peaks of a rectangular room are 90° apart."""
    rng = np.random.default_rng(0)
    src = _walls([10.0, 100.0], 400, rng)
    tgt = src @ yaws_about([37.0])[0].T
    h_s, h_t = wall_histogram(src, np.eye(3)), wall_histogram(tgt, np.eye(3))
    assert int(np.argmax(h_s)) in (9, 10, 11, 99, 100, 101)
    got = prior(h_s, h_t)
    assert got.usable and len(got.yaws) == 4 and got.walls == (800, 800)
    assert min(yaw_gap(y, 37.0) for y in got.yaws) < 0.5
    assert sorted(round(y) % 90 for y in got.yaws) == [37] * 4
    assert yaw_gap(got.yaws[1], got.yaws[0]) == pytest.approx(180.0)
    assert (yaw_gap(350, 10), yaw_gap(-90, 270), yaw_gap(0, 180), yaw_gap(725, 0)) == (
        20,
        0,
        180,
        5,
    )


def test_levelling_comes_before_the_histogram():
    """The same walls in a cloud pitched by 25°: with its levelling the histogram is the
    level cloud's; without it the walls no longer count as walls."""
    rng = np.random.default_rng(1)
    level = _walls([30.0, 120.0], 300, rng)
    c, s = np.cos(np.radians(25)), np.sin(np.radians(25))
    pitch = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    tilted = level @ pitch.T
    fix = leveling(pitch @ [0.0, 1.0, 0.0], 1)
    np.testing.assert_allclose(wall_histogram(tilted, fix), wall_histogram(level, np.eye(3)))
    assert wall_histogram(tilted, np.eye(3)).sum() < 0.8 * wall_histogram(level, np.eye(3)).sum()


def test_a_prior_without_walls_or_without_a_peak_is_not_used():
    rng = np.random.default_rng(2)
    floor_only = np.tile([0.0, 1.0, 0.0], (500, 1))
    h = wall_histogram(floor_only, np.eye(3))
    none = prior(h, h)
    assert none.walls == (0, 0) and not none.usable and none.yaws == ()
    t = rng.uniform(0, 2 * np.pi, 5000)  # walls facing every way: a flat correlation
    round_room = np.stack([np.cos(t), np.zeros_like(t), np.sin(t)], 1)
    flat = prior(wall_histogram(round_room, np.eye(3)), wall_histogram(round_room, np.eye(3)))
    assert flat.peak_ratio < MIN_PEAK_RATIO and not flat.usable
    few = _walls([0.0], MIN_WALLS // 2, rng)
    assert not prior(wall_histogram(few, np.eye(3)), wall_histogram(few, np.eye(3))).usable


@pytest.fixture(scope="module")
def turned_pair(real_dir: Path):
    """The first real pair with its source turned 150° about y, and that pair's truth."""
    p = next(iter(ThreeDMatchBenchmark(real_dir.parent, missing="skip")))
    turn = yaws_about([150.0])[0]
    src = (p.source @ turn.T).astype(np.float32)
    truth = p.transform.copy()
    truth[:3, :3] = truth[:3, :3] @ turn.T
    return src, p.target, truth


def test_a_real_pairs_walls_give_its_yaw(turned_pair):
    src, tgt, truth = turned_pair
    us, ut = estimate_up(src, 0.05), estimate_up(tgt, 0.05)
    ls, lt = leveling(us.direction), leveling(ut.direction)
    got = prior(wall_histogram(us.normals, ls), wall_histogram(ut.normals, lt))
    assert got.usable
    lev = lt @ truth[:3, :3] @ ls.T  # the truth between the levelled clouds: about a yaw
    yaw = np.degrees(np.arctan2(lev[2, 0], lev[0, 0]))
    assert min(yaw_gap(y, yaw) for y in got.yaws) < 5


def test_the_search_on_the_walls_yaws_registers_the_turned_pair(turned_pair):
    src, tgt, truth = turned_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    r = search(model, src, tgt, voxel_size=0.05, yaw_candidates="walls")
    assert r.prior is not None and r.prior.usable and r.yaws == list(r.prior.yaws)
    assert len(r.scores) == len(r.coarse_scores) == 4
    reg = lr.register(src, tgt, yaw_candidates="walls", two_sided=False)
    assert reg.search_prior and reg.to_json()["search_prior"] and len(reg.search_scores) == 4
    assert reg.search_yaw in r.yaws
    assert rre(reg.transform, truth) < 5 and rte(reg.transform, truth) < 0.1
    grid = lr.register(src, tgt, two_sided=False, yaw_candidates="grid")
    assert not grid.search_prior and len(grid.search_scores) == 12
    snapped = search(model, src, tgt, voxel_size=0.05, yaw_candidates="snapped")
    grid = grid_yaws(12)
    moved = [k for k in range(12) if snapped.yaws[k] != grid[k]]
    assert len(moved) == 4 and len(snapped.scores) == 12
    for k in moved:  # each prior yaw took the grid slot nearest it
        assert yaw_gap(snapped.yaws[k], grid[k]) <= 15
    assert sorted(snapped.yaws[k] for k in moved) == sorted(y % 360 for y in r.prior.yaws)
    with pytest.raises(ValueError, match="yaw_candidates"):
        lr.register(src, tgt, yaw_candidates="prior")


def test_the_cli_searches_the_walls_yaws_when_asked(turned_pair, tmp_path, capsys):
    from lahnet_rs.cli import main

    src, tgt, _ = turned_pair
    np.save(tmp_path / "s.npy", src)
    np.save(tmp_path / "t.npy", tgt)
    args = ["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--one-sided"]
    assert main([*args, "--yaw-candidates", "walls"]) == 0
    assert "; 4 candidates)" in capsys.readouterr().out
    assert main([*args, "--yaw-candidates", "walls", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["search_prior"] is True and len(out["search_scores"]) == 4
    assert main([*args, "--yaw-candidates", "staged", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["search_early"] is True and len(out["search_scores"]) == 12
    with pytest.raises(SystemExit):
        main([*args, "--yaw-candidates", "prior"])


def test_the_staged_search_stops_at_the_priors_yaws_after_a_confident_estimate(turned_pair):
    """The turned pair's walls put a grid yaw near its truth among the first four: their
    estimate is confident, so the other eight copies are never described."""
    src, tgt, truth = turned_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    r = search(model, src, tgt, voxel_size=0.05, yaw_candidates="staged")
    assert r.early and r.prior is not None and r.prior.usable and r.yaws == grid_yaws(12)
    first = _prior_first(12, r.prior)
    assert first is not None and len(first) == 4 and r.index in first
    assert [k for k in range(12) if r.coarse_scores[k]] == sorted(first)
    assert confident(r.scored) and not r.scored.result.sampled
    quick = search(model, src, tgt, voxel_size=0.05, yaw_candidates="staged", sc2_sample=1000)
    assert quick.early and quick.index == r.index and quick.scored.result.sampled
    assert rre(unturned(quick.scored.transform, quick.rotation), truth) < 5
    reg = lr.register(src, tgt, two_sided=False)  # staged and sampled: the defaults
    assert reg.search_early and reg.to_json()["search_early"] and reg.search_prior
    assert rre(reg.transform, truth) < 5 and rte(reg.transform, truth) < 0.1
    assert not lr.register(src, tgt, two_sided=False, yaw_candidates="grid").search_early


def test_without_a_confident_estimate_the_staged_search_is_the_grid_search(
    turned_pair, monkeypatch
):
    """Nothing is confident above a share of 1: the staged search goes on to the whole grid
    and ends exactly where the grid search does (each candidate's scores draw from its own
    seed, its features do not depend on the batch), as it does without a usable prior."""
    import lahnet_rs.rotation_search as rs
    import lahnet_rs.yaw as yw

    src, tgt, _ = turned_pair
    model = lr.load_model(Path(lr.__file__).parent / "weights" / "default")
    grid = search(model, src, tgt, voxel_size=0.05, free_space=True, yaw_candidates="grid")
    calls: list[int] = []
    spy = rs._features
    monkeypatch.setattr(rs, "_features", lambda *a, **k: calls.append(len(a[1])) or spy(*a, **k))
    monkeypatch.setattr(rs, "CONFIDENT_SHARE", 1.01)
    staged = search(model, src, tgt, voxel_size=0.05, free_space=True, yaw_candidates="staged")
    # the shortcut's try; the first stage and its winner's re-orientation; the rest of the
    # grid. The grid's winner is the first stage's, with the same estimate, so its
    # re-orientation (copy and score) is the first stage's, reused
    assert calls == [1, 4, 1, 8]
    calls.clear()
    monkeypatch.setattr(rs, "FIRST_STAGE_FLOOR", 1.01)  # no first-stage winner worth turning
    hopeless = search(model, src, tgt, voxel_size=0.05, free_space=True, yaw_candidates="staged")
    assert calls == [1, 4, 8, 1]
    # with register's sc2 sample the first stage's scores stop at it, and are made again in
    # full for the grid stage
    stops: list[bool] = []
    score = rs._score
    monkeypatch.setattr(
        rs, "_score", lambda *a, **k: (lambda s: stops.append(rs._stopped(s)) or s)(score(*a, **k))
    )
    sampled = search(
        model, src, tgt, voxel_size=0.05, free_space=True, yaw_candidates="staged", sc2_sample=1000
    )
    assert any(stops) and not sampled.scored.result.sampled
    monkeypatch.undo()
    monkeypatch.setattr(yw, "MIN_WALLS", 10**9)  # no cloud shows that many walls
    blind = search(model, src, tgt, voxel_size=0.05, free_space=True, yaw_candidates="staged")
    assert blind.prior is not None and not blind.prior.usable
    for r in (staged, hopeless, blind, sampled):
        assert not r.early and r.index == grid.index and r.scores == grid.scores
        assert r.coarse_scores == grid.coarse_scores and r.violations == grid.violations
        assert np.array_equal(r.src_features, grid.src_features)
        assert np.array_equal(r.scored.transform, grid.scored.transform)
