"""The transformer diagnostics on real pairs in minutes, no training (issue: GT/IT).

    python3 scripts/diagnose_transformers.py [--shared ../shared] [--pairs 20]
        [--voxel 0.05] [--threads 2]

The bundled FCGF weights carry a full LAHNet (Group + Interaction Transformers, zero-init
branches, so its features are exactly FCGF's): forward passes on the first ``--pairs``
dev-val pairs (redkitchen 30-59) of 3DMatch and of 3DLoMatch report, per cloud, the windows
per level and their diameter, and the Interaction Transformer's partner statistics for each
partner rule on the features it would see (hubs: share of windows taking the most common
partner; distinct partners / windows; accuracy against the ground-truth window overlap;
chance = 1 / windows of the other cloud). Features: effective rank, random-pair cosine.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    import torch

    import lahnet_rs as lr
    from lahnet_rs.data.threedmatch import ThreeDMatchBenchmark
    from lahnet_rs.model import LAHNet
    from lahnet_rs.model.attention import PARTNER_RULES
    from lahnet_rs.model.diagnostics import Probe, feature_stats, window_stats
    from lahnet_rs.pipeline import resolve_model

    torch.set_num_threads(args.threads)
    lr.set_num_threads(args.threads)
    fcgf = resolve_model("default")
    c = fcgf.config
    full = LAHNet(
        channels=c.channels,
        tr_channels=c.tr_channels,
        group_transformer=True,
        interaction_transformer=True,
        voxel_size=c.voxel_size,
    ).eval()
    full.backbone.load_state_dict(fcgf.backbone.state_dict())
    real = args.shared / "data" / "real"
    others = [r for r in PARTNER_RULES if r != "argmax"]
    print(f"bundled FCGF weights + zero-init GT/IT, {args.voxel} m, first {args.pairs} pairs")
    for name in ("3DMatch", "3DLoMatch"):
        bench = ThreeDMatchBenchmark(
            real / "3dmatch-dev", name, real / "benchmarks", split="dev-val"
        )
        probe = Probe(full, partner_rules=others)
        stats: dict[str, list[float]] = {}
        chance = []
        for k in range(min(args.pairs, len(bench))):
            p = bench[k]
            plans = [full.plan(lr.voxelize(x, args.voxel)[0]) for x in (p.source, p.target)]
            probe.set_truth(p.transform, args.voxel)
            with torch.no_grad(), probe:
                fp, _ = full(plans[0], plans[1])
            for s in (
                feature_stats(fp.numpy(), seed=k),
                *(window_stats(q, args.voxel) for q in plans),
            ):
                for key, v in s.items():
                    stats.setdefault(key, []).append(v)
            chance.append(1 / len(plans[1].windows[(3, full.config.it_window)]))
        s = {**{k: float(np.mean(v)) for k, v in stats.items()}, **probe.summary()}
        print(f"\n{name} dev-val ({min(args.pairs, len(bench))} pairs)")
        for lv, size in full.config.window_specs:
            print(
                f"  windows of {size} at level {lv}: {s[f'win{lv}_{size}_n']:.1f} per cloud, "
                f"diameter {s[f'win{lv}_{size}_diam']:.2f} m"
            )
        print(
            f"  features: effective rank {s['erank']:.1f} / 32, random-pair cosine {s['cos']:.3f}"
        )
        print(f"  IT partners (chance accuracy {np.mean(chance):.3f}):")
        for rule, tag in [("argmax", "it")] + [(r, f"it_{r}") for r in others]:
            print(
                f"    {rule:<13} top share {s[f'{tag}_top_share']:.2f}  distinct "
                f"{s[f'{tag}_distinct']:.2f}  accuracy {s[f'{tag}_acc']:.3f}"
            )


if __name__ == "__main__":
    main()
