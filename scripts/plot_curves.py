"""Validation curves of training runs (metrics.csv of `lahnet train`) as one PNG.

python3 scripts/plot_curves.py --out python/lahnet_rs/docs/dev_curves.png \
    LABEL=RUN_DIR [LABEL=RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for spec in args.runs:
        label, _, run = spec.partition("=")
        with open(Path(run) / "metrics.csv", newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["val_fmr"]]
        t0 = None
        with open(Path(run) / "metrics.csv", newline="") as f:
            t0 = float(next(csv.DictReader(f))["time"])
        steps = [int(r["step"]) for r in rows]
        minutes = [(float(r["time"]) - t0) / 60 for r in rows]
        for ax, key, name in zip(
            axes, ("val_rr", "val_fmr", "val_ir"), ("RR", "FMR", "IR"), strict=True
        ):
            ax.plot(steps, [100 * float(r[key]) for r in rows], marker=".", label=label)
            ax.set_title(f"dev-val {name} (%)")
            ax.set_xlabel("step (batch of 4 pairs)")
        axes[0].annotate(
            f"{minutes[-1]:.0f} min", (steps[-1], 100 * float(rows[-1]["val_rr"])), fontsize=8
        )
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
