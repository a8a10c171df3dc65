"""Synthetic generator throughput on this machine.

    python3 benches/bench_synth.py [--pairs 20] [--threads 0]

Indoor pairs per minute (640x480 depth camera, 3 frames per fragment, 8 fragments per
scene, 1 cm grid, PLY + gt files written) for a 3DMatch-like band (0.3-1.0) and a
3DLoMatch-like band (0.1-0.3), and outdoor LiDAR scans per second (64 beams x 1800).
Target: >= 60 indoor pairs per minute. Writes results/bench_synth.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import lahnet_rs as lr
from lahnet_rs.data import synth_indoor, synth_outdoor


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    lr.set_num_threads(args.threads)
    rows = {}
    for name, band in (
        ("3DMatch-like 0.3-1.0", (0.3, 1.0)),
        ("3DLoMatch-like 0.1-0.3", (0.1, 0.3)),
    ):
        with tempfile.TemporaryDirectory() as d:
            rep = synth_indoor(d, args.pairs, overlap=band, seed=100)
            rows[name] = {
                "pairs": rep.pairs,
                "fragments": rep.fragments,
                "scenes": rep.scenes,
                "seconds": rep.seconds,
                "pairs_per_minute": rep.pairs_per_minute,
            }
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        synth_outdoor(d, scans=30, seed=100)
        rows["outdoor LiDAR"] = {"scans": 30, "seconds": time.perf_counter() - t}
    print(f"\nsynthetic generator, {lr.get_num_threads()} threads")
    print(f"{'mode':<26}{'pairs':>7}{'frags':>7}{'seconds':>9}{'pairs/min':>11}")
    for name, r in rows.items():
        if "pairs" in r:
            print(
                f"{name:<26}{r['pairs']:>7}{r['fragments']:>7}{r['seconds']:>9.1f}"
                f"{r['pairs_per_minute']:>11.1f}"
            )
    o = rows["outdoor LiDAR"]
    print(
        f"{'outdoor LiDAR (scans)':<26}{o['scans']:>7}{'':>7}{o['seconds']:>9.1f}"
        f"{60 * o['scans'] / o['seconds']:>11.1f}  (scans/min)"
    )
    out = Path("results")
    out.mkdir(exist_ok=True)
    (out / "bench_synth.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
