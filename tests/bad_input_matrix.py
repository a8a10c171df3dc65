"""The bad-input matrix: every public function, every argument replaced in turn by hostile
values, each call classified. Run as a script in a child process (``python
tests/bad_input_matrix.py REPORT``) so that a crash kills the child, not the test run; the
child writes one JSON line per case *before* running it, so a crash names its case.

Outcomes:
  ok      returned (allowed where the value may be legal: 0, None, large seeds)
  clear   ValueError / TypeError / LahnetError naming the problem
  unclear any other exception (a bug: the user gets no reason)
  silent  returned although the value is never legal (NaN, wrong type): a wrong answer
  hang    ran past the per-case limit
A crash shows as a "start" line without its outcome.
"""

from __future__ import annotations

import atexit
import json
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

import lahnet_rs as lr
from lahnet_rs import metrics
from lahnet_rs.rotation_search import yaw_rotations

CASE_SECONDS = 20
RNG = np.random.default_rng(0)
PTS = RNG.uniform(0, 1, (200, 3)).astype(np.float32)
PTS2 = PTS + np.float32(0.01)
CORR = np.stack([np.arange(200), np.arange(200)], axis=1)
FEAT = RNG.normal(size=(50, 8)).astype(np.float32)
COORDS = np.unique(RNG.integers(0, 12, (300, 3)), axis=0).astype(np.int32)
NAN = float("nan")


class Never:
    """Marks a bad value that no argument may accept: accepting it is a silent wrong answer."""

    def __init__(self, value: Any, label: str) -> None:
        self.value, self.label = value, label


def _arr(*shape: int, fill: float | None = None, dtype: Any = np.float32) -> np.ndarray:
    if fill is None:
        return RNG.uniform(0, 1, shape).astype(dtype)
    return np.full(shape, fill, dtype=dtype)


def _nan_rows(a: np.ndarray) -> np.ndarray:
    b = np.array(a, dtype=np.float32, copy=True)
    b[3, 1] = np.nan
    return b


# Values any argument may meet. Never(...) ones must be refused by every argument.
GENERIC: list[tuple[str, Any]] = [
    ("none", None),
    ("zero", 0),
    ("minus1", -1),
    ("big_int", 2**40),
    ("int64_overflow", 2**64),
    ("int_huge", 10**30),
    ("neg_float", -0.5),
    ("tiny_float", 1e-30),
    ("huge_float", 1e30),
    ("nan", Never(NAN, "nan")),
    ("inf", Never(float("inf"), "inf")),
    ("neg_inf", Never(float("-inf"), "-inf")),
    ("str", Never("x", "str")),
    ("object", Never(object(), "object")),
    ("empty_list", []),
    ("empty_points", np.zeros((0, 3), np.float32)),
    ("one_point", np.zeros((1, 3), np.float32)),
    ("shape_n2", np.zeros((5, 2), np.float32)),
    ("shape_3d", np.zeros((2, 3, 3), np.float32)),
    ("nan_points", Never(_nan_rows(PTS), "array with NaN")),
    ("huge_points", _arr(10, 3, fill=1e20)),
    ("complex", Never(np.zeros((5, 3), complex), "complex array")),
    ("strings", Never(np.array([["a", "b", "c"]]), "str array")),
    ("scaled_transform", np.diag([2.0, 2, 2, 1])),
    ("reflection", np.diag([1.0, 1, -1, 1])),
    ("nan_transform", Never(np.full((4, 4), NAN), "NaN transform")),
    ("int_array", np.ones((4, 3), np.int64)),
    ("bool", True),
]

# Values that are never a legal value of *this* argument although generic ones may be.
NEVER_FOR: dict[str, set[str]] = {
    "transform": {"scaled_transform", "reflection"},
    "init": {"scaled_transform", "reflection"},
    "t_est": {"scaled_transform", "reflection"},
    "t_gt": {"scaled_transform", "reflection"},
}


def _specs() -> list[tuple[str, Callable[..., Any], dict[str, Any]]]:
    """(name, function, valid keyword arguments) of the public API."""
    eye = np.eye(4)
    info = np.eye(6)
    return [
        ("voxel_downsample", lr.voxel_downsample, {"points": PTS, "voxel_size": 0.1}),
        ("voxelize", lr.voxelize, {"points": PTS, "voxel_size": 0.1}),
        (
            "partition",
            lr.partition,
            {
                "points": PTS,
                "window_size": 16,
                "bins": 8,
                "rounds": 2,
                "scheme": "paper",
                "seed": 0,
            },
        ),
        ("lsh_projections", lr.lsh_projections, {"bins": 8, "rounds": 2, "seed": 0}),
        ("random_frame", lr.random_frame, {"seed": 0}),
        ("knn", lr.knn, {"points": PTS, "queries": PTS2, "k": 2}),
        ("planar_normals", lr.planar_normals, {"points": PTS, "k": 4, "flatness": 0.05}),
        ("mutual_matches", lr.mutual_matches, {"feat_src": FEAT, "feat_tgt": FEAT[::-1]}),
        ("overlap_ratio", lr.overlap_ratio, {"src": PTS, "tgt": PTS2, "transform": eye, "r": 0.05}),
        ("radius_pairs", lr.radius_pairs, {"src": PTS, "tgt": PTS2, "r": 0.05, "transform": eye}),
        (
            "ransac",
            lr.ransac,
            {
                "src_points": PTS,
                "tgt_points": PTS2,
                "correspondences": CORR,
                "distance": 0.05,
                "max_iterations": 200,
                "confidence": 0.99,
                "seed": 0,
                "edge_ratio": 0.9,
                "refine_rounds": 1,
            },
        ),
        (
            "sc2",
            lr.sc2,
            {
                "src_points": PTS,
                "tgt_points": PTS2,
                "correspondences": CORR,
                "distance": 0.05,
                "k1": 10,
                "k2": 5,
                "power_iterations": 5,
                "seed_ratio": 0.1,
                "refine_rounds": 1,
                "weighted_refit": True,
            },
        ),
        (
            "yaw_rotations",
            yaw_rotations,
            {"steps": 12, "axis": 1},
        ),
        (
            "icp",
            lr.icp,
            {
                "source": PTS,
                "target": PTS2,
                "init": eye,
                "max_distance": 0.05,
                "max_iterations": 10,
                "tolerance": 1e-6,
            },
        ),
        (
            "estimate",
            lr.estimate,
            {
                "source_points": PTS,
                "target_points": PTS2,
                "correspondences": CORR,
                "distance": 0.05,
                "max_iterations": 200,
                "estimator": "ransac",
            },
        ),
        (
            "geometry_plan",
            lr.geometry_plan,
            {
                "coords": COORDS,
                "levels": 3,
                "conv1_kernel": 3,
                "windows": [(1, 16)],
                "bins": 8,
                "rounds": 2,
                "seed": 0,
            },
        ),
        ("set_num_threads", lr.set_num_threads, {"n": 0}),
        ("rre", metrics.rre, {"t_est": eye, "t_gt": eye}),
        ("rte", metrics.rte, {"t_est": eye, "t_gt": eye}),
        ("rmse_3dmatch", metrics.rmse_3dmatch, {"t_est": eye, "t_gt": eye, "info": info}),
        (
            "inlier_ratio",
            metrics.inlier_ratio,
            {"src": PTS, "tgt": PTS2, "correspondences": CORR, "t_gt": eye, "tau1": 0.1},
        ),
        (
            "feature_match_recall",
            metrics.feature_match_recall,
            {"inlier_ratios": [0.1, 0.02], "tau2": 0.05},
        ),
        ("LAHNetConfig", lambda **kw: lr.LAHNetConfig.from_dict(kw), _config_kwargs()),
    ]


def _config_kwargs() -> dict[str, Any]:
    return {
        "it_window": 32,
        "gt_windows": [128, 64],
        "channels": [8, 8, 16, 16],
        "bins": 64,
        "cwn": 2,
        "voxel_size": 0.05,
        "normalize": True,
    }


def cases() -> Iterator[tuple[str, Callable[[], Any], bool]]:
    """(case name, thunk, never_legal) for every spec x argument x generic value, plus the
    file readers over hostile files."""
    for name, fn, valid in _specs():
        for arg in valid:
            for label, value in GENERIC:
                never = isinstance(value, Never) or label in NEVER_FOR.get(arg, set())
                v = value.value if isinstance(value, Never) else value
                kwargs = {**valid, arg: v}
                yield f"{name}.{arg}={label}", (lambda fn=fn, kw=kwargs: fn(**kw)), never
    yield from _file_cases()


def _file_cases() -> Iterator[tuple[str, Callable[[], Any], bool]]:
    tmp = Path(tempfile.mkdtemp(prefix="lahnet-bad-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)  # the thunks read it until exit
    pcd_head = (
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
        "POINTS {n}\nDATA {mode}\n"
    )
    files: dict[str, bytes] = {
        "empty.ply": b"",
        "garbage.ply": b"ply\nformat nonsense\n",
        "lying.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n"
        b"property float x\nproperty float y\nproperty float z\nend_header\n" + bytes(24),
        "ascii_short.pcd": pcd_head.format(n=10, mode="ascii").encode() + b"1 2 3\n",
        "binary_short.pcd": pcd_head.format(n=10**9, mode="binary").encode() + bytes(12),
        "compressed_lie.pcd": pcd_head.format(n=10, mode="binary_compressed").encode()
        + np.array([33, 10**9], "<u4").tobytes()
        + bytes([31])
        + bytes(32),
        "compressed_huge.pcd": pcd_head.format(n=2**31, mode="binary_compressed").encode()
        + np.array([33, 2**32 - 4], "<u4").tobytes()
        + bytes([31])
        + bytes(32),
        "nan.npy": b"",
        "bad.npz": b"PK\x03\x04garbage",
        "pickle.pth": b"\x80\x04cos\nsystem\n(S'echo owned'\ntR.",
        "odd.bin": bytes(13),
        "unknown.xyz": b"1 2 3\n",
    }
    for fname, data in files.items():
        path = tmp / fname
        if fname == "nan.npy":
            np.save(path, np.full((5, 3), np.nan, np.float32))
        else:
            path.write_bytes(data)
        yield f"read_points.{fname}", (lambda p=path: lr.read_points(p)), True
    yield "read_points.missing", (lambda: lr.read_points(tmp / "missing.ply")), True
    yield "read_points.directory", (lambda: lr.read_points(tmp)), True
    for fname, text in {
        "huge_window.json": {"format": "lahnet-model/1", "config": {"it_window": 1e12}},
        "huge_gt.json": {"format": "lahnet-model/1", "config": {"gt_windows": [2**40, 64]}},
        "not_model.json": {"format": "other"},
        "list.json": [1, 2, 3],
    }.items():
        base = tmp / fname
        base.write_text(json.dumps(text))
        base.with_suffix(".safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
        yield f"load_model.{fname}", (lambda p=base: lr.load_model(p)), True
    (tmp / "broken.json").write_text("{")
    yield "load_model.broken_json", (lambda: lr.load_model(tmp / "broken")), True
    (tmp / "deep.json").write_text("[" * 100_000 + "]" * 100_000)  # RecursionError in json
    (tmp / "deep.safetensors").write_bytes(b"")
    yield "load_model.deep_json", (lambda: lr.load_model(tmp / "deep")), True


def classify(thunk: Callable[[], Any], never: bool) -> tuple[str, str]:
    def alarm(*_: Any) -> None:
        raise TimeoutError

    signal.signal(signal.SIGALRM, alarm)
    signal.alarm(CASE_SECONDS)
    try:
        thunk()
    except TimeoutError:
        return "hang", f"over {CASE_SECONDS} s"
    except (ValueError, TypeError, lr.LahnetError) as e:
        return "clear", f"{type(e).__name__}: {str(e)[:160]}"
    except Exception as e:  # anything else reaching a user is a bug of ours
        return "unclear", f"{type(e).__name__}: {str(e)[:160]}"
    finally:
        signal.alarm(0)
    return ("silent" if never else "ok"), ""


def main(report: str, start: int = 0) -> int:
    lr.set_num_threads(2)
    with open(report, "a") as out:
        for k, (name, thunk, never) in enumerate(cases()):
            if k < start:
                continue
            out.write(json.dumps({"case": name, "index": k, "start": True}) + "\n")
            out.flush()
            t = time.perf_counter()
            outcome, detail = classify(thunk, never)
            lr.set_num_threads(2)  # a case may have changed it
            row = {
                "case": name,
                "outcome": outcome,
                "detail": detail,
                "seconds": round(time.perf_counter() - t, 3),
            }
            out.write(json.dumps(row) + "\n")
            out.flush()
    return 0


def run_matrix(report: Path, *, case_seconds: float = CASE_SECONDS + 10) -> list[dict[str, Any]]:
    """Runs the matrix in child processes; a child that dies (crash) or stalls inside one
    case (a hang the in-process alarm cannot interrupt: Rust code) is recorded against that
    case and a new child continues after it. Returns the outcome rows."""
    import subprocess

    report.write_text("")
    start = 0
    while True:
        child = subprocess.Popen([sys.executable, __file__, str(report), str(start)])
        while child.poll() is None:
            time.sleep(0.5)
            rows = _rows(report)
            last = rows[-1] if rows else None
            if last and last.get("start") and time.time() - report.stat().st_mtime > case_seconds:
                child.kill()
                child.wait()
                break
        rows = _rows(report)
        if child.returncode == 0:
            return [r for r in rows if "outcome" in r]
        last = rows[-1]
        if not last.get("start"):  # died between cases: nothing to blame, a bug to see
            raise RuntimeError(f"matrix child exited {child.returncode} between cases")
        outcome = "crash" if child.returncode not in (-9,) else "hang"
        with open(report, "a") as out:
            out.write(
                json.dumps(
                    {
                        "case": last["case"],
                        "outcome": outcome,
                        "detail": f"exit {child.returncode}",
                        "seconds": 0,
                    }
                )
                + "\n"
            )
        start = last["index"] + 1


def _rows(report: Path) -> list[dict[str, Any]]:
    """The complete lines of the report: the parent polls it while a child may be in the
    middle of writing one (a partial last line was read once, on a loaded machine)."""
    lines = report.read_text().split("\n")[:-1]  # what follows the last newline is unfinished
    return [json.loads(line) for line in lines if line.strip()]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 0))
