"""The bad-input suite (docs/errors.md): the matrix of every public function x hostile
values in crash-isolated child processes, property-based inputs (hypothesis), the CLI, and
the silent-wrong-answer cases one by one."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import lahnet_rs as lr
from lahnet_rs import cli, metrics

HERE = Path(__file__).parent
CLEAR = (ValueError, TypeError, lr.LahnetError)


def _matrix():
    spec = importlib.util.spec_from_file_location("bad_input_matrix", HERE / "bad_input_matrix.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_matrix_has_no_crash_hang_unclear_or_silent_case(tmp_path):
    rows = _matrix().run_matrix(tmp_path / "report.jsonl")
    outcomes = Counter(r["outcome"] for r in rows)
    bad = [
        f"{r['outcome']} {r['case']} {r['detail']}"
        for r in rows
        if r["outcome"] not in ("ok", "clear")
    ]
    assert not bad, "\n".join(bad[:40])
    assert len(rows) > 2000 and outcomes["clear"] > 2000, outcomes


def test_matrix_runner_records_a_crash_and_goes_on(tmp_path, monkeypatch):
    """The runner itself: a case that kills its process is blamed and the rest still run."""
    mod = _matrix()
    script = tmp_path / "crashy.py"
    script.write_text(
        "import json, os, sys\n"
        "out = open(sys.argv[1], 'a')\n"
        "start = int(sys.argv[2]) if len(sys.argv) > 2 else 0\n"
        "for k in range(start, 3):\n"
        "    out.write(json.dumps({'case': f'c{k}', 'index': k, 'start': True}) + '\\n')\n"
        "    out.flush()\n"
        "    if k == 1:\n"
        "        os.abort()\n"
        "    out.write(json.dumps({'case': f'c{k}', 'outcome': 'ok', 'detail': ''}) + '\\n')\n"
    )
    monkeypatch.setattr(mod, "__file__", str(script))
    rows = mod.run_matrix(tmp_path / "r.jsonl")
    assert [(r["case"], r["outcome"]) for r in rows] == [
        ("c0", "ok"),
        ("c1", "crash"),
        ("c2", "ok"),
    ]


# -- properties ---------------------------------------------------------------------------

ANY_FLOAT = st.floats(width=32, allow_nan=True, allow_infinity=True)
CLOUDS = hnp.arrays(
    np.float32,
    st.tuples(st.integers(0, 40), st.integers(1, 4)),
    elements=st.one_of(ANY_FLOAT, st.floats(-10, 10, width=32)),
)
INTS = st.one_of(st.integers(-(2**70), 2**70), st.integers(-3, 300))
FAST = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))


def _finite_or_refused(fn, *args, **kwargs):
    try:
        out = fn(*args, **kwargs)
    except CLEAR:
        return None
    return out


@FAST
@given(CLOUDS, st.one_of(ANY_FLOAT.map(float), st.floats(0.01, 2)))
def test_voxel_downsample_any_input(points, voxel):
    out = _finite_or_refused(lr.voxel_downsample, points, voxel)
    if out is not None:
        assert np.isfinite(out).all() and out.shape[1] == 3 and len(out) <= len(points)


@FAST
@given(CLOUDS, INTS, st.sampled_from(lr.SCHEMES), INTS)
def test_partition_any_input(points, window, scheme, seed):
    w = _finite_or_refused(lr.partition, points, window, scheme=scheme, seed=seed, bins=8)
    if w is not None:
        assert sorted(w.order.tolist()) == list(range(len(points)))
        assert w.index.shape[1] == window


@FAST
@given(CLOUDS, CLOUDS, INTS)
def test_knn_any_input(points, queries, k):
    out = _finite_or_refused(lr.knn, points, queries, k)
    if out is not None:
        dist, idx = out
        assert np.isfinite(dist).all() and ((idx >= 0) & (idx < len(points))).all()


@FAST
@given(
    CLOUDS,
    hnp.arrays(
        np.int64, st.tuples(st.integers(0, 30), st.integers(1, 3)), elements=st.integers(-5, 60)
    ),
    ANY_FLOAT.map(float),
)
def test_ransac_any_input(points, corr, distance):
    res = _finite_or_refused(lr.ransac, points, points, corr, distance=distance, max_iterations=100)
    if res is not None:
        t = res.transform
        assert np.isfinite(t).all()
        np.testing.assert_allclose(t[:3, :3].T @ t[:3, :3], np.eye(3), atol=1e-6)


@FAST
@given(
    hnp.arrays(
        np.float64, st.tuples(st.integers(3, 5), st.integers(3, 5)), elements=st.floats(-3, 3)
    )
)
def test_metrics_refuse_non_rigid_transforms(m):
    t = np.eye(4)
    k = min(m.shape[0], 4)
    t[: min(k, 3), : min(m.shape[1], 3)] = m[: min(k, 3), :3]
    rigid = (
        np.abs(t[:3, :3].T @ t[:3, :3] - np.eye(3)).max() <= 1e-3 and np.linalg.det(t[:3, :3]) > 0
    )
    for fn in (metrics.rre, metrics.rte):
        if rigid:
            assert fn(t, np.eye(4)) >= 0
        else:
            with pytest.raises(ValueError, match="rigid"):
                fn(t, np.eye(4))


# -- silent wrong answers, one by one ----------------------------------------------------


def test_knn_refuses_coordinates_whose_squares_overflow():
    far = np.array([[1e20, 0, 0], [0, 0, 0]], np.float32)
    with pytest.raises(ValueError, match="within"):
        lr.knn(far, far[:1])
    d, i = lr.knn(
        np.array([[1e17, 0, 0], [0, 0, 0]], np.float32), np.array([[1e17, 0, 0]], np.float32)
    )
    assert i[0, 0] == 0 and d[0, 0] == 0


@pytest.mark.parametrize("bad", [np.diag([2.0, 2, 2, 1]), np.diag([1.0, 1, -1, 1])])
def test_non_rigid_transforms_are_refused_everywhere(bad):
    pts = np.random.default_rng(0).uniform(size=(50, 3)).astype(np.float32)
    for call in (
        lambda: lr.icp(pts, pts, init=bad),
        lambda: lr.overlap_ratio(pts, pts, bad, 0.1),
        lambda: lr.radius_pairs(pts, pts, 0.1, bad),
        lambda: metrics.rre(bad, np.eye(4)),
        lambda: metrics.rte(np.eye(4), bad),
        lambda: metrics.rmse_3dmatch(bad, np.eye(4), np.eye(6)),
        lambda: metrics.inlier_ratio(pts, pts, [[0, 0]], bad),
    ):
        with pytest.raises(ValueError, match="rigid"):
            call()


def test_nan_never_counts_in_metrics():
    pts = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="NaN"):
        metrics.inlier_ratio(np.full((4, 3), np.nan), pts, [[0, 0]], np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        metrics.feature_match_recall([0.2, float("nan")])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        metrics.feature_match_recall([0.2, 1.5])
    # complex values are refused, not cast to their real part (numpy warns and drops it)
    with pytest.raises(TypeError, match="inlier_ratios"):
        metrics.feature_match_recall(np.array([0.2, 0.3 + 1j]))
    with pytest.raises(TypeError, match="info"):
        metrics.rmse_3dmatch(np.eye(4), np.eye(4), np.eye(6) * (1 + 1j))


def test_radius_pairs_refuses_an_output_beyond_its_limit(monkeypatch):
    # 20k x 20k points all within r: 4e8 pairs > 2^28, refused instead of 3 GB allocated.
    pts = np.zeros((20_000, 3), np.float32)
    with pytest.raises(ValueError, match="smaller radius"):
        lr.radius_pairs(pts, pts, 1.0)


def test_read_points_refuses_nan_unless_asked(tmp_path):
    pts = np.ones((6, 3), np.float32)
    pts[2, 0] = np.nan
    np.save(tmp_path / "c.npy", pts)
    with pytest.raises(ValueError, match="1 of 6 points are NaN"):
        lr.read_points(tmp_path / "c.npy")
    assert lr.read_points(tmp_path / "c.npy", drop_nonfinite=True).shape == (5, 3)
    with pytest.raises(FileNotFoundError):
        lr.read_points(tmp_path / "none.npy")
    with pytest.raises(ValueError, match="no such file"):
        lr.read_points(tmp_path / "none.npy")


def test_model_files_are_validated_on_load(tmp_path, tiny_model):
    model = lr.LAHNet(lr.LAHNetConfig.from_dict(tiny_model))
    base = tmp_path / "m"
    model.save(base)
    meta = json.loads(base.with_suffix(".json").read_text())
    for key, value, match in (
        ("it_window", 1e12, "it_window must be an integer"),
        ("it_window", 10**12, r"it_window must be in \[1, 4096\]"),
        ("gt_windows", [2**40, 64], "gt_windows"),
        ("channels", [8, 8, 16, 16], "tensor shapes"),  # weights of another width
        ("scheme", "nope", "scheme"),
    ):
        bad = {**meta, "config": {**meta["config"], key: value}}
        base.with_suffix(".json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=match) as e:
            lr.load_model(base)
        assert "m.json" in str(e.value) or "m.safetensors" in str(e.value)


# -- the command line ---------------------------------------------------------------------


def _cli(capsys, *argv: str) -> tuple[int, str]:
    try:
        rc = cli.main(list(argv))
    except SystemExit as e:  # argparse's own errors
        rc = int(e.code or 0)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["train", "--set", "lr=NaN", "--data", "x", "--out", "{tmp}/r"], "lr must be in"),
        (["train", "--batch-size", "0", "--data", "x", "--out", "{tmp}/r"], "batch_size"),
        (["train", "--config", "{tmp}/bad.yaml", "--out", "{tmp}/r"], "not valid YAML"),
        (["train", "--data", "x", "--out", "{tmp}/old"], "already holds a training run"),
        (["train", "--data", "x", "--out", "{tmp}/old", "--resume", "--overwrite"], "exclude"),
        (["train", "--set", 'model={"it_window": 1e12}', "--data", "x"], "it_window"),
        (["synth", "--overlap", "0-0.000001", "--out", "{tmp}/s"], "narrower"),
        (["synth", "--pairs", "-3", "--out", "{tmp}/s"], "pairs"),
        (["register", "{tmp}/a.npy", "{tmp}/a.npy", "--device", "nope"], "unknown device"),
        (["register", "{tmp}/a.npy", "{tmp}/a.npy", "--num-points", "0"], "num_points"),
        (["register", "{tmp}/a.npy", "{tmp}/a.npy", "--voxel-size", "-1"], "voxel_size"),
        (["register", "{tmp}/a.npy", "{tmp}/none.npy"], "no such file"),
        (["--threads", "100000", "demo"], "num_threads"),
        (["synth", "--overlap", "x", "--out", "{tmp}/s"], "LO-HI"),
    ],
)
def test_cli_errors_are_one_line_and_exit_2(capsys, tmp_path, argv, match):
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metrics.csv").write_text("epoch\n")
    np.save(tmp_path / "a.npy", np.random.default_rng(0).uniform(size=(500, 3)))
    rc, err = _cli(capsys, *(a.replace("{tmp}", str(tmp_path)) for a in argv))
    assert rc == 2, err
    assert "Traceback" not in err and match in err, err
    assert err.strip().splitlines()[-1].startswith("lahnet") or "error:" in err


def test_cli_model_with_a_huge_window_fails_cleanly(tmp_path, tiny_model):
    """It used to abort the interpreter (exit 134) when registering."""
    model = lr.LAHNet(lr.LAHNetConfig.from_dict(tiny_model))
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["config"]["it_window"] = 10**12
    (tmp_path / "m.json").write_text(json.dumps(meta))
    np.save(tmp_path / "a.npy", np.random.default_rng(0).uniform(size=(500, 3)))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "lahnet_rs.cli",
            "register",
            str(tmp_path / "a.npy"),
            str(tmp_path / "a.npy"),
            "--weights",
            str(tmp_path / "m"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().startswith("lahnet: error:") and "it_window" in r.stderr
