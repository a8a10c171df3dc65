"""Generates docs/RESULTS.md from `lahnet evaluate` runs (lahnet_rs.evaluate), so every
number in it comes from a rerunnable command:

    python3 scripts/make_results.py --synth DIR --real ../shared/data/real \
        [--fcgf W] [--extra "LABEL=W" ...] --out results/

``--synth DIR`` holds ``test-3dm`` (3DMatch-like, seed 100) and ``test-3dlo`` (3DLoMatch-like,
seed 101) written by `lahnet synth` with seeds never used in training. Evaluations already
in ``--out`` are reused (the runner resumes per pair), so a rerun only re-reads them.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from lahnet_rs.evaluate import EvalConfig, evaluate

PUBLISHED = """\
Published (paper, 3DMatch / 3DLoMatch, 5000 points, trained on 3DMatch's train split):

| configuration | 3DMatch FMR | RR | IR | 3DLoMatch FMR | RR | IR |
|---|---|---|---|---|---|---|
| FCGF backbone (no GT, no IT) | 97.5 | 89.9 | 76.7 | 77.5 | 63.4 | 34.2 |
| + Group Transformer | 98.1 | 93.7 | 80.4 | 81.5 | 67.8 | 38.6 |
| + GT + Interaction Transformer (LAHNet) | 98.4 | 94.2 | 81.3 | 83.3 | 68.2 | 39.2 |
"""


NOT_MEASURED = """\
What could not be measured here: the full 3DMatch (1623 pairs) / 3DLoMatch (1781) and KITTI
benchmarks need the datasets, which this machine cannot download; the published rows were
trained on 3DMatch's training scenes at 2.5 cm for 100+ epochs on GPUs, ours on a few hundred
synthetic pairs at 5 cm for about an hour on one CPU thread, so the two sets of numbers are
not comparable, only placed side by side. The real rows above are three pairs of one scene.
"""


def run(out: Path, **kw: Any) -> tuple[dict[str, Any], list[dict[str, str]]]:
    cfg = EvalConfig(out=str(out), **kw)
    summary = evaluate(cfg, progress=False)
    assert summary is not None
    with open(out / "pairs.csv") as f:
        rows = list(csv.DictReader(f))
    return summary, rows


def _kind(weights: str) -> str:
    from lahnet_rs.pipeline import resolve_model

    c = resolve_model(weights).config
    parts = [n for n, on in (("GT", c.group_transformer), ("IT", c.interaction_transformer)) if on]
    return "LAHNet " + "+".join(parts) if parts else "FCGF config"


def _tag(label: str) -> str:
    """A folder name for a method's evaluation: "FCGF config" -> "fcgf-config"."""
    words = ("".join(c for c in w if c.isalnum()) for w in label.lower().split())
    return "-".join(w for w in words if w)


def pct(v: float) -> str:
    return f"{100 * v:.1f}"


def ablation_table(results: dict[str, dict[str, Any]], points: list[int]) -> list[str]:
    lines = [
        "| method | metric | " + " | ".join(str(n) for n in points) + " |",
        "|---|---|" + "---|" * len(points),
    ]
    for name, summary in results.items():
        for metric, label in (("fmr_nonmutual", "FMR"), ("ir_mutual", "IR"), ("rr", "RR")):
            cells = [pct(summary["by_points"][str(n)]["mean_std"][metric][0]) for n in points]
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return lines


def real_table(rows_by_method: dict[str, list[dict[str, str]]], n: int) -> list[str]:
    lines = [
        "| method | pair | RRE (°) | RTE (cm) | IR (%) | RRE < 5° and RTE < 10 cm |",
        "|---|---|---|---|---|---|",
    ]
    for name, rows in rows_by_method.items():
        for r in rows:
            if int(r["num_points"]) != n:
                continue
            rre, rte = float(r["rre"]), float(r["rte"])
            ok = "yes" if rre < 5 and rte < 0.1 else "no"
            lines.append(
                f"| {name} | {r['i']}-{r['j']} | {rre:.2f} | {100 * rte:.1f} | "
                f"{100 * float(r['ir_mutual']):.1f} | {ok} |"
            )
    return lines


def model_table(methods: dict[str, tuple[str, str]]) -> list[str]:
    from lahnet_rs.pipeline import resolve_model

    lines = [
        "| method | Group Transformer | Interaction Transformer | channels | parameters |",
        "|---|---|---|---|---|",
    ]
    for name, (method, weights) in methods.items():
        if method != "lahnet":
            continue
        m = resolve_model(weights)
        c = m.config
        n = sum(p.numel() for p in m.parameters())
        gt, it = ("yes" if v else "no" for v in (c.group_transformer, c.interaction_transformer))
        lines.append(f"| {name} | {gt} | {it} | {list(c.channels)} | {n:,} |")
    return lines


def timing_table(real: Path, weights: str, repeats: int = 3) -> list[str]:
    """Whole pipeline (LAHNet + mutual matching + RANSAC) against Open3D FPFH + RANSAC on
    the same real pairs, median of ``repeats``."""
    import lahnet_rs as lr
    from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
    from lahnet_rs.evaluate import open3d_fpfh_ransac

    bench = ThreeDMatchBenchmark(str(real), "3DMatch", missing="skip")
    model = lr.load_model(weights)
    v = float(model.config.voxel_size or 0.025)
    lines = [
        f"| pair | lahnet register (s) | Open3D FPFH + RANSAC (s) | lahnet / Open3D ({v} m) |",
        "|---|---|---|---|",
    ]
    for p in bench:
        ours, theirs = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            lr.register(p.source, p.target, model=model)
            ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            open3d_fpfh_ransac(p.source, p.target, v)
            theirs.append(time.perf_counter() - t)
        a, b = float(np.median(ours)), float(np.median(theirs))
        lines.append(f"| {p.i}-{p.j} | {a:.2f} | {b:.2f} | {a / b:.2f}x |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--synth", required=True)
    ap.add_argument("--real", default="../shared/data/real")
    ap.add_argument("--lahnet", default="default")
    ap.add_argument("--fcgf", help="FCGF-configuration weights, when the default is not one")
    ap.add_argument(
        "--extra", action="append", default=[], help="LABEL=WEIGHTS: another model's rows"
    )
    ap.add_argument("--out", default="results")
    ap.add_argument("--doc", default="python/lahnet_rs/docs/RESULTS.md")
    ap.add_argument("--points", default="5000,2500,1000,500,250")
    ap.add_argument("--default-label", help="label of the default weights' rows")
    args = ap.parse_args()
    points = [int(v) for v in args.points.split(",")]
    out, synth = Path(args.out), Path(args.synth)
    label = args.default_label or f"default weights ({_kind(args.lahnet)})"
    methods = {label: ("lahnet", args.lahnet)}
    for item in args.extra:
        label, _, weights = item.partition("=")
        methods[label] = ("lahnet", weights)
    if args.fcgf:
        methods["FCGF config"] = ("lahnet", args.fcgf)
    methods["FPFH + RANSAC"] = ("fpfh", "default")
    doc = [
        "# Results",
        "",
        "Generated by `scripts/make_results.py` from `lahnet evaluate` runs (protocols of",
        "docs/evaluation.md: FMR non-mutual at tau1 0.1 m / tau2 5 %, IR of mutual matches,",
        "RR over pairs j - i > 1 with the gt.info RMSE <= 0.2 m; %). Inputs:",
        "",
        "```",
        "lahnet synth --out test-3dm --pairs 16 --seed 100 --grid 0.02",
        "lahnet synth --out test-3dlo --pairs 10 --seed 101 --grid 0.02 --overlap 0.1-0.3 "
        "--benchmark 3DLoMatch",
        f"python3 scripts/make_results.py {shlex.join(sys.argv[1:])}",
        "```",
        "",
        "Seeds 100 and 101 were never used for training (training: seed 11, validation: 12).",
        "",
        *model_table(methods),
        "",
    ]
    for bench, folder in (("3DMatch", "test-3dm"), ("3DLoMatch", "test-3dlo")):
        results = {}
        for name, (method, weights) in methods.items():
            tag = _tag(name)
            results[name], _ = run(
                out / f"synth-{bench}-{tag}",
                benchmark=bench,
                data_root=str(synth / folder),
                method=method,
                weights=weights,
                voxel_size=0.05,
                num_points=tuple(points),
            )
        pairs = next(iter(results.values()))["pairs"]
        doc += [f"## Synthetic {bench}-like benchmark ({folder}, {pairs} pairs, 5 cm voxels)", ""]
        doc += [*ablation_table(results, points), ""]
    real_rows = {}
    for name, (method, weights) in methods.items():
        tag = _tag(name)
        _, real_rows[name] = run(
            out / f"real-{tag}",
            benchmark="3DMatch",
            data_root=args.real,
            method=method,
            weights=weights,
            voxel_size=0.05,
            missing="skip",
            num_points=(5000,),
        )
    doc += ["## Real 3DMatch pairs (../shared/data/real, 7-scenes-redkitchen, 5000 points)", ""]
    doc += [*real_table(real_rows, 5000), ""]
    doc += ["## Timing: whole pipeline vs Open3D FPFH + RANSAC (same pairs, this CPU)", ""]
    doc += timing_table(
        Path(args.real),
        args.lahnet
        if args.lahnet != "default"
        else str(Path(__file__).resolve().parents[1] / "python/lahnet_rs/weights/default"),
    )
    doc += [
        "",
        "`lahnet register`: voxelise, features, mutual matching and RANSAC (50 000 iterations,",
        "confidence 0.999), median of 3 runs; Open3D: voxel_down_sample, normals, FPFH and",
        "`registration_ransac_based_on_feature_matching` (mutual filter, same distance and",
        "iteration budget).",
        "",
        PUBLISHED,
        NOT_MEASURED,
    ]
    Path(args.doc).write_text("\n".join(doc) + "\n")
    print(json.dumps({"written": args.doc}))


if __name__ == "__main__":
    main()
