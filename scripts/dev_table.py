"""Markdown table of `lahnet evaluate --split dev-val` runs: FMR / IR / RR by sampled points.

    python3 scripts/dev_table.py LABEL=OUT_DIR [LABEL=OUT_DIR ...]

Each OUT_DIR is an evaluate output folder (summary.json); FMR is non-mutual, IR mutual, as
docs/evaluation.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    rows = []
    for spec in argv:
        label, _, out = spec.partition("=")
        s = json.loads((Path(out) / "summary.json").read_text())
        bench = s["config"]["benchmark"]
        points = list(s["by_points"])
        if not rows:
            rows.append("| method | benchmark | metric | " + " | ".join(points) + " |")
            rows.append("|---" * (len(points) + 3) + "|")
        for key, name in (("fmr_nonmutual", "FMR"), ("ir_mutual", "IR"), ("rr", "RR")):
            cells = [f"{100 * s['by_points'][n]['mean_std'][key][0]:.1f}" for n in points]
            rows.append(
                f"| {label} | {bench} ({s['pairs']}) | {name} | " + " | ".join(cells) + " |"
            )
        bins = s.get("by_rotation", [])
        if bins:
            txt = ", ".join(
                f"{b['from_deg']:g}-{b['to_deg']:g}°: "
                + ("-" if b["rr"] != b["rr"] else f"{100 * b['rr']:.0f}")
                + f" ({b['pairs']})"
                for b in bins
            )
            rows.append(
                f"| {label} | {bench} | RR by rotation | {txt} |" + " |" * (len(points) - 1)
            )
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
