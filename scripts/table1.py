#!/usr/bin/env python3
"""Intersection angles between the images of the simulator's presets, in the
layout of the seed paper's Table 1 (mean angle in degrees over common points).

Usage: .venv/bin/python scripts/table1.py
"""

import json


def main():
    from rpcblock.core.geometry.angles import intersection_angles
    from rpcblock.core.simulate.block import PRESETS, generate

    out = {}
    for name, f in PRESETS.items():
        block = generate(f(), with_dems=False)
        m = block.measurements
        t = intersection_angles(block.rpcs, m.point_id, m.image_id, m.sample, m.line)
        print(f"\n### {name}\n")
        print("| image | " + " | ".join(t.image_ids) + " |")
        print("|---" * (len(t.image_ids) + 1) + "|")
        for i, a in enumerate(t.image_ids):
            cells = []
            for j in range(len(t.image_ids)):
                if j <= i:
                    cells.append("")
                elif t.counts[i, j]:
                    cells.append(f"{t.angles[i, j]:.3f}" if t.angles[i, j] >= 0.1
                                 else f"{t.angles[i, j]:.4f}")
                else:
                    cells.append("-")
            print(f"| {a} | " + " | ".join(cells) + " |")
        out[name] = [list(p) for p in t.pairs()]
    print(json.dumps({"table": "table1", "pairs": out}))


if __name__ == "__main__":
    main()
