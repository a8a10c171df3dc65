"""Training throughput on this CPU: LAHNet vs the FCGF configuration, one run.

    python3 benches/bench_train.py [--steps 6] [--batch-size 2] [--threads 2]

3DMatch-size synthetic pairs (``synth_indoor``, default camera, 1 cm fragments), 2.5 cm
voxels, the full recipe (loading, rotation, positives, plans in the main process, forward,
hardest-contrastive loss, backward, SGD). Pairs per second over the steps after the first.
Writes results/bench_train.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
from pathlib import Path

import torch

import lahnet_rs as lr
from lahnet_rs.data import synth_indoor
from lahnet_rs.train import TrainConfig, Trainer

CONFIGS = {"LAHNet": {}, "FCGF": {"group_transformer": False, "interaction_transformer": False}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "data"
        synth_indoor(data, args.steps * args.batch_size, seed=3)
        for name, model in CONFIGS.items():
            out = Path(d) / name
            cfg = TrainConfig(
                data=[str(data)],
                out=str(out),
                epochs=1,
                batch_size=args.batch_size,
                progress=False,
                model=model,
            )
            Trainer(cfg).fit()
            log = [r for r in csv.DictReader(open(out / "metrics.csv")) if r["loss"]]
            t = [float(r["time"]) for r in log]
            rate = args.batch_size * (len(t) - 1) / (t[-1] - t[0])
            rows[name] = {
                "steps": len(t),
                "pairs_per_s": rate,
                "final_loss": float(log[-1]["loss"]),
            }
    print(f"\ntraining throughput, 2.5 cm, batch {args.batch_size}, {args.threads} threads, CPU")
    for name, r in rows.items():
        print(f"{name:<8}{r['pairs_per_s']:8.3f} pairs/s  ({r['steps']} steps)")
    ratio = rows["FCGF"]["pairs_per_s"] / rows["LAHNet"]["pairs_per_s"]
    print(f"LAHNet / FCGF time per pair: {ratio:.2f}x")
    Path("results").mkdir(exist_ok=True)
    Path("results/bench_train.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
