"""The evaluation runner: protocol numbers, resume, shards, real benchmark files, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

import lahnet_rs as lr
from lahnet_rs.data import ThreeDMatchBenchmark, synth_indoor
from lahnet_rs.data.scan import DepthCamera
from lahnet_rs.evaluate import EvalConfig, evaluate, threshold_curves


@pytest.fixture(scope="module")
def setup(tmp_path_factory, tiny_model) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("eval")
    synth_indoor(
        root / "bench",
        4,
        seed=31,
        camera=DepthCamera(width=160, height=120, fx=131.0, fy=131.0),
        grid=0.03,
        fragments_per_scene=6,
    )
    torch.manual_seed(0)
    lr.LAHNet(**tiny_model).save(root / "tiny")
    return root / "bench", root / "tiny"


def _cached_sample(out: Path, key: int, n: int = 800) -> tuple[np.ndarray, ...]:
    """A pair's cached features and the runner's samples of them: (sp, sf, tp, tf, si, ti)."""
    z = np.load(out / "features" / f"{key}.npz")
    sp, sf, tp, tf = z["sp"], z["sf"], z["tp"], z["tf"]
    rng = np.random.default_rng([0, key, n])
    si = rng.choice(len(sp), min(n, len(sp)), replace=False)
    ti = rng.choice(len(tp), min(n, len(tp)), replace=False)
    return sp, sf, tp, tf, si, ti


def cfg(bench: Path, weights: Path, out: Path, **kw) -> EvalConfig:
    return EvalConfig(
        data_root=str(bench),
        weights=str(weights),
        out=str(out),
        voxel_size=0.08,
        num_points=(800, 200),
        **kw,
    )


def test_runner_numbers_match_an_independent_computation(setup, tmp_path: Path) -> None:
    bench, weights = setup
    summary = evaluate(cfg(bench, weights, tmp_path / "a"), progress=False)
    assert summary is not None and summary["pairs"] == 4
    assert {"summary.json", "summary.md", "pairs.csv"} <= {
        p.name for p in (tmp_path / "a").iterdir()
    }
    rows = [json.loads(p.read_text()) for p in sorted((tmp_path / "a" / "pairs").glob("*.json"))]
    pairs = ThreeDMatchBenchmark(bench).pairs
    for row in rows:
        p = pairs[row["key"]]
        z = np.load(tmp_path / "a" / "features" / f"{row['key']}.npz")
        sp, sf, tp, tf = z["sp"], z["sf"], z["tp"], z["tf"]
        rng = np.random.default_rng([0, row["key"], 800])
        si = rng.choice(len(sp), min(800, len(sp)), replace=False)
        ti = rng.choice(len(tp), min(800, len(tp)), replace=False)
        # non-mutual nearest feature with scipy, residuals under the ground truth
        _, nn = cKDTree(tf[ti]).query(sf[si])
        moved = sp[si] @ p.transform[:3, :3].T + p.transform[:3, 3]
        ir = float((np.linalg.norm(moved - tp[ti][nn], axis=1) < 0.1).mean())
        assert row["n"]["800"]["ir_nonmutual"] == pytest.approx(ir, abs=1e-6)
        x = row["n"]["800"]
        assert x["rmse"] == pytest.approx(
            lr.metrics.rmse_3dmatch(x["transform"], p.transform, p.info)
        )
    by = summary["by_points"]["800"]
    scenes = by["scenes"]
    fmr = [
        np.mean([r["n"]["800"]["ir_mutual"] > 0.05 for r in rows if r["scene"] == s])
        for s in scenes
    ]
    assert by["mean_std"]["fmr_mutual"][0] == pytest.approx(float(np.mean(fmr)))
    curves = threshold_curves(rows, 800)
    assert curves["fmr_vs_tau1"].shape == (20,) and (np.diff(curves["fmr_vs_tau1"]) >= 0).all()


def test_resume_and_shards_give_the_same_summary(setup, tmp_path: Path) -> None:
    bench, weights = setup
    one = evaluate(cfg(bench, weights, tmp_path / "one"), progress=False)
    stamp = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "pairs").iterdir()}
    again = evaluate(cfg(bench, weights, tmp_path / "one"), progress=False)
    assert stamp == {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "pairs").iterdir()}
    assert again == one
    assert evaluate(cfg(bench, weights, tmp_path / "sh", shard=(0, 2)), progress=False) is None
    both = evaluate(cfg(bench, weights, tmp_path / "sh", shard=(1, 2)), progress=False)
    assert both is not None
    assert both["by_points"] == one["by_points"]


def test_estimate_on_all_matches_and_settings_guard(setup, tmp_path: Path) -> None:
    """--estimate-on all gives the estimator every nearest feature (what register does);
    the per-pair record holds the estimate's inliers; other settings in the same --out, or
    retrained weights under the same path, are refused."""
    bench, weights = setup
    out = tmp_path / "all"
    # the published sc2 estimate (the free-space judged one: tests/test_freespace.py)
    plain = dict(estimator="sc2", estimate_on="all", free_space_rivals=False)
    evaluate(cfg(bench, weights, out, **plain), progress=False)
    pairs = ThreeDMatchBenchmark(bench).pairs
    for f in sorted((out / "pairs").glob("*.json")):
        row = json.loads(f.read_text())
        x = row["n"]["800"]
        sp, sf, tp, tf, si, ti = _cached_sample(out, row["key"])
        c = lr.mutual_matches(sf[si], tf[ti], mutual=False)
        c = np.stack([si[c[:, 0]], ti[c[:, 1]]], 1)
        r = lr.sc2(sp, tp, c, distance=0.16)
        np.testing.assert_allclose(x["transform"], r.transform)
        assert x["est_inliers"] == int(r.inliers.sum()) and x["corr_nonmutual"] == len(c)
        assert pairs[row["key"]].i == row["i"]
    with pytest.raises(ValueError, match="estimate_on"):
        evaluate(cfg(bench, weights, out, estimator="sc2"), progress=False)
    with pytest.raises(ValueError, match="compat_distance"):
        evaluate(cfg(bench, weights, out, **plain, compat_distance=0.08), progress=False)
    with pytest.raises(ValueError, match="sc2 estimator only"):
        cfg(bench, weights, tmp_path / "s", compat_distance=0.08)
    with pytest.raises(ValueError, match="compat_distance"):
        cfg(bench, weights, tmp_path / "s", estimator="sc2", compat_distance=-1.0)
    with pytest.raises(ValueError, match="estimate_on"):
        cfg(bench, weights, tmp_path / "s", estimate_on="one-way")
    with pytest.raises(ValueError, match="search_scorer"):
        cfg(bench, weights, tmp_path / "s", search_scorer="mac")
    with pytest.raises(TypeError, match="shortcut"):
        cfg(bench, weights, tmp_path / "s", shortcut="no")
    with pytest.raises(TypeError, match="level"):
        cfg(bench, weights, tmp_path / "s", level="estimate")
    torch.manual_seed(1)
    lr.LAHNet(**json.loads((Path(str(weights) + ".json")).read_text())["config"]).save(
        tmp_path / "w2"
    )
    retrained = tmp_path / "w2"
    evaluate(cfg(bench, retrained, tmp_path / "w"), progress=False)
    torch.manual_seed(2)
    lr.LAHNet(**json.loads((Path(str(retrained) + ".json")).read_text())["config"]).save(retrained)
    with pytest.raises(ValueError, match="weights_digest"):
        evaluate(cfg(bench, retrained, tmp_path / "w"), progress=False)


def test_estimate_on_both_gives_sc2_the_two_way_matches(setup, tmp_path: Path) -> None:
    """--estimate-on both: every sampled point's nearest feature in either direction, with
    sc2's compatibility threshold passed through."""
    bench, weights = setup
    out = tmp_path / "both"
    both = dict(estimator="sc2", estimate_on="both", compat_distance=0.08)
    c = cfg(bench, weights, out, **both, free_space_rivals=False)  # the published estimate
    evaluate(c, progress=False)
    for f in sorted((out / "pairs").glob("*.json")):
        row = json.loads(f.read_text())
        x = row["n"]["800"]
        sp, sf, tp, tf, si, ti = _cached_sample(out, row["key"])
        m = lr.two_way_matches(sf[si], tf[ti])
        m = np.stack([si[m[:, 0]], ti[m[:, 1]]], 1)
        r = lr.sc2(sp, tp, m, distance=0.16, compat_distance=0.08)
        np.testing.assert_allclose(x["transform"], r.transform)
        assert x["corr_both"] == len(m) >= x["corr_nonmutual"]
        assert x["est_inliers"] == int(r.inliers.sum())


def test_estimate_on_top_gives_sc2_each_points_nearest_features(setup, tmp_path: Path) -> None:
    """--estimate-on top, sc2's default for lahnet indoors: every sampled source point's
    top_k(n) nearest target features (3, or fewer where n is large), judged by free space."""
    from lahnet_rs.evaluate import _judged_sc2, top_k

    assert [top_k(n) for n in (250, 1000, 2500, 3333, 3334, 5000, 10_000, 20_000)] == [
        3,
        3,
        3,
        3,
        3,
        2,
        1,
        1,
    ]
    bench, weights = setup
    out = tmp_path / "top"
    c = cfg(bench, weights, out, estimator="sc2")  # top is sc2's default with the rivals
    assert c.free_space_rivals and c.estimate_on == "top"
    assert cfg(bench, weights, out, estimator="sc2", free_space_rivals=False).estimate_on == (
        "mutual"
    )
    assert cfg(bench, weights, out).estimate_on == "mutual"  # RANSAC: the published protocol
    evaluate(c, progress=False)
    for f in sorted((out / "pairs").glob("*.json")):
        row = json.loads(f.read_text())
        x = row["n"]["800"]
        sp, sf, tp, tf, si, ti = _cached_sample(out, row["key"])
        m = lr.top_k_matches(sf[si], tf[ti], 3)
        assert (m[::3] == lr.mutual_matches(sf[si], tf[ti], mutual=False)).all()
        m = np.stack([si[m[:, 0]], ti[m[:, 1]]], 1)
        r = _judged_sc2(sp, tp, m, 0.16, None)
        np.testing.assert_allclose(x["transform"], r.transform)
        assert x["corr_top"] == len(m) == 3 * len(si)
        assert x["est_inliers"] == int(r.inliers.sum())
    with pytest.raises(ValueError, match="mutual, all, both or top"):
        cfg(bench, weights, out, estimator="sc2", estimate_on="top3")


def test_sc2_sweep_reproduces_the_runner(setup, tmp_path: Path) -> None:
    """scripts/sc2_sweep.py re-samples the cached features as the runner does: its
    "judged" setting's RR (free-space judged runner-ups, the runner's default for lahnet)
    equals the runner's pooled RR of the same pairs."""
    bench, weights = setup
    out = tmp_path / "sweep"
    c = cfg(bench, weights, out, estimator="sc2", estimate_on="all")
    assert c.free_space_rivals
    evaluate(c, progress=False)
    rows = [json.loads(f.read_text()) for f in sorted((out / "pairs").glob("*.json"))]
    ok = [r["n"]["800"]["success"] for r in rows if r["j"] - r["i"] > 1]
    script = Path(__file__).parents[1] / "scripts" / "sc2_sweep.py"
    run = [
        sys.executable,
        str(script),
        str(out),
        "--variants",
        "base,judged",
        "--num-points",
        "800",
    ]
    text = subprocess.run(run, capture_output=True, text=True, check=True).stdout
    judged = next(line for line in text.splitlines() if line.split()[:1] == ["judged"])
    assert f"RR {100 * np.mean(ok):5.1f}" in judged and f"pairs={len(ok)}" in text


def test_real_benchmark_files(bench_dir: Path, real_dir: Path, setup, tmp_path: Path) -> None:
    root = bench_dir.parent
    counts = {}
    for name in ("3DMatch", "3DLoMatch"):
        b = ThreeDMatchBenchmark(root, name, missing="keep")
        counts[name] = (len(b), sum(p.j - p.i > 1 for p in b.pairs), len(b.scenes))
    assert counts == {"3DMatch": (1623, 1279, 8), "3DLoMatch": (1781, 1726, 8)}
    _, weights = setup
    s = evaluate(
        EvalConfig(
            data_root=str(root),
            weights=str(weights),
            out=str(tmp_path / "r"),
            missing="skip",
            voxel_size=0.05,
            num_points=(1000,),
        ),
        progress=False,
    )
    assert s is not None and s["pairs"] == 3
    assert list(s["by_points"]["1000"]["scenes"]) == ["7-scenes-redkitchen"]


def test_fpfh_baseline_on_real_pairs(bench_dir: Path, real_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("open3d")
    s = evaluate(
        EvalConfig(
            data_root=str(bench_dir.parent),
            method="fpfh",
            missing="skip",
            out=str(tmp_path / "f"),
            num_points=(5000,),
        ),
        progress=False,
    )
    assert s is not None and s["by_points"]["5000"]["mean_std"]["rr"][0] > 0.4


def test_fpfh_uses_the_weights_voxel_size(tmp_path: Path) -> None:
    from lahnet_rs.pipeline import model_voxel_size

    """`--method fpfh` is compared with `lahnet evaluate` on the same voxels by default."""
    learned = EvalConfig(data_root=str(tmp_path), out=str(tmp_path / "a"))
    fpfh = EvalConfig(data_root=str(tmp_path), out=str(tmp_path / "b"), method="fpfh")
    assert fpfh.voxel_size == learned.voxel_size == model_voxel_size("default") == 0.05
    kitti = EvalConfig(
        data_root=str(tmp_path), out=str(tmp_path / "c"), method="fpfh", benchmark="KITTI"
    )
    assert kitti.voxel_size == 0.3


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lahnet_rs.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_end_to_end_and_errors(setup, tmp_path: Path) -> None:
    bench, weights = setup
    r = run_cli(
        "evaluate",
        "--data-root",
        str(bench),
        "--weights",
        str(weights),
        "--out",
        str(tmp_path / "e"),
        "--voxel-size",
        "0.08",
        "--num-points",
        "500",
        "--plots",
        "--no-progress",
    )
    assert r.returncode == 0, r.stderr
    assert "| points |" in r.stdout and (tmp_path / "e" / "fmr_thresholds.png").is_file()
    assert (tmp_path / "e" / "recall_vs_points.png").is_file()
    frag = next(bench.rglob("cloud_bin_*.ply"))
    r = run_cli(
        "register",
        str(frag),
        str(frag),
        "--weights",
        str(weights),
        "--voxel-size",
        "0.08",
        "--num-points",
        "300",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    assert np.asarray(json.loads(r.stdout)["transform"]).shape == (4, 4)
    (tmp_path / "bad.ply").write_bytes(b"not a ply at all")
    for args in (
        ("register", str(tmp_path / "bad.ply"), str(frag), "--weights", str(weights)),
        ("register", str(tmp_path / "nope.ply"), str(frag)),
        ("evaluate", "--data-root", str(tmp_path / "nothing")),
    ):
        r = run_cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lahnet: error:"), r.stderr
