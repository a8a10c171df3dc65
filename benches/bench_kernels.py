"""How close the Rust sparse-convolution kernels run to this CPU's dense GEMM, in one run.

    python3 benches/bench_kernels.py [--config fcgf|lahnet] [--threads 2]

One training step (forward, hardest-contrastive loss, backward) of the 32-256-channel
configuration on 3DMatch-size synthetic pairs at 2.5 cm (as benches/bench_train.py), with
every Rust kernel call timed: the convolution (``apply``; the input gradient is the same
kernel on the transposed pairs) and the weight gradient (``wgrad``). Each kernel class
(kind, channels, level sizes) is reported in GMAC/s (pairs x c_in x c_out per second)
beside a dense ``torch.matmul`` of the same widths on the same number of rows in the
same run: the rate this CPU reaches when nothing is sparse (docs/performance.md, "What
bounds training"). Writes results/bench_kernels.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import torch

import lahnet_rs as lr
import lahnet_rs.model.sparse as sparse
from lahnet_rs.data import synth_indoor
from lahnet_rs.data.collate import collate_pairs
from lahnet_rs.train import TrainConfig, Trainer

CONFIGS = {"lahnet": {}, "fcgf": {"group_transformer": False, "interaction_transformer": False}}


class Timed:
    """Stands in for the native module inside the sparse convolution: times each kernel
    call and counts its multiply-adds (pairs come from the maps it built)."""

    def __init__(self, native: Any) -> None:
        self.native = native
        self.pairs: dict[int, int] = {}
        self.rows: dict[tuple, list[float]] = defaultdict(lambda: [0.0, 0, 0])

    def __getattr__(self, name: str) -> Any:
        return getattr(self.native, name)

    def conv_map(self, inp: Any, out: Any, ptr: Any, n_in: int, n_out: int) -> Any:
        m = self.native.conv_map(inp, out, ptr, n_in, n_out)
        self.pairs[id(m)] = int(ptr[-1])
        return m

    def _timed(self, kind: str, ci: int, co: int, x: Any, cmap: Any, call: Any, rows: Any) -> Any:
        """Runs ``call`` and books its time and multiply-adds under its kernel class;
        ``rows``: its output rows, or None to read them from its result."""
        t = time.perf_counter()
        out = call()
        r = self.rows[(kind, ci, co, x.shape[0], out.shape[0] if rows is None else rows)]
        r[0] += time.perf_counter() - t
        r[1] += 1
        r[2] += self.pairs[id(cmap)] * ci * co
        return out

    def conv_apply(self, x: Any, w: Any, cmap: Any, by_input: bool = False) -> Any:
        def call() -> Any:
            return self.native.conv_apply(x, w, cmap, by_input=by_input)

        return self._timed("apply", w.shape[1], w.shape[2], x, cmap, call, None)

    def conv_weight_grad(self, x: Any, g: Any, cmap: Any, transposed: bool = False) -> Any:
        def call() -> Any:
            return self.native.conv_weight_grad(x, g, cmap, transposed=transposed)

        return self._timed("wgrad", x.shape[1], g.shape[1], x, cmap, call, g.shape[0])


def dense_rate(rows: int, c_in: int, c_out: int, repeats: int = 5) -> float:
    """GMAC/s of a dense (rows, c_in) x (c_in, c_out) float32 matmul (best of repeats)."""
    a, b = torch.randn(rows, c_in), torch.randn(c_in, c_out)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return rows * c_in * c_out / best / 1e9


def step(tr: Trainer, ds: Any, k: int) -> float:
    """One training step of the trainer's own (items 2k, 2k+1); its wall time."""
    t = time.perf_counter()
    tr.step(collate_pairs([ds[2 * k], ds[2 * k + 1]]), 0, k)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="fcgf", choices=sorted(CONFIGS))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as d:
        synth_indoor(Path(d) / "data", 4, seed=3)
        cfg = TrainConfig(
            data=[str(Path(d) / "data")],
            out=str(Path(d) / "o"),
            epochs=1,
            batch_size=2,
            progress=False,
            model=CONFIGS[args.config],
        )
        tr = Trainer(cfg)
        tr.model.train()
        ds = tr.dataset
        ds.set_epoch(0)
        step(tr, ds, 0)  # warm-up: maps, allocations
        timed = Timed(sparse._native)
        sparse._native = timed
        try:
            wall = step(tr, ds, 1)
        finally:
            sparse._native = timed.native
    total = sum(r[0] for r in timed.rows.values())
    print(
        f"{args.config}, one training step at 2.5 cm, batch 2, {args.threads} threads: "
        f"{wall:.2f} s wall, Rust kernels {total:.2f} s ({100 * total / wall:.0f} %)"
    )
    print(
        f"{'kernel':<6} {'c_in':>5} {'c_out':>5} {'rows in':>8} {'rows out':>8} {'calls':>5} "
        f"{'ms':>7} {'GMAC/s':>7} {'dense':>7} {'ratio':>6}"
    )
    out = []
    for key, (dt, calls, macs) in sorted(timed.rows.items(), key=lambda kv: -kv[1][0]):
        kind, ci, co, n_in, n_out = key
        dense = dense_rate(max(n_in, n_out), ci, co)
        rate = macs / dt / 1e9
        print(
            f"{kind:<6} {ci:>5} {co:>5} {n_in:>8} {n_out:>8} {calls:>5} {1000 * dt:>7.1f} "
            f"{rate:>7.1f} {dense:>7.1f} {rate / dense:>6.2f}"
        )
        out.append(
            {
                "kind": kind,
                "c_in": ci,
                "c_out": co,
                "rows_in": n_in,
                "rows_out": n_out,
                "calls": calls,
                "ms": 1000 * dt,
                "gmac_s": rate,
                "dense_gmac_s": dense,
            }
        )
    macs = sum(r[2] for r in timed.rows.values())
    print(f"all kernels: {macs / 1e9:.1f} GMAC in {total:.2f} s = {macs / total / 1e9:.1f} GMAC/s")
    Path("results").mkdir(exist_ok=True)
    Path("results/bench_kernels.json").write_text(
        json.dumps(
            {
                "config": args.config,
                "threads": args.threads,
                "wall_s": wall,
                "kernels_s": total,
                "gmac": macs / 1e9,
                "rows": out,
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
