#!/usr/bin/env python3
"""Generation time of the simulator's presets (and optionally the large block),
with their RPC fit errors. Ends with one JSON line.

Usage: .venv/bin/python bench/simulate_presets.py [--images 1000 --points 100000]
(``--images N --points M`` add the large block of N images and M tie points;
``--large-images`` and ``--large-points`` are the same options.)
"""

import argparse
import json
import tempfile
import time


def main(argv=None):
    from rpcblock.core.simulate.block import PRESETS, generate, large_block
    from rpcblock.core.simulate.output import write_block

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", "--large-images", dest="large_images", type=int, default=0)
    ap.add_argument("--points", "--large-points", dest="large_points", type=int, default=100_000)
    args = ap.parse_args(argv)
    rows = []
    specs = [(name, f()) for name, f in PRESETS.items()]
    if args.large_images:
        specs.append(("large", large_block(args.large_images, args.large_points)))
    for name, spec in specs:
        t0 = time.perf_counter()
        block = generate(spec)
        t_gen = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_block(block, tempfile.mkdtemp(prefix="rpcblock-bench-"))
        t_write = time.perf_counter() - t0
        row = {"preset": name, "images": len(block.images), "points": int(block.point_id.size),
               "measurements": len(block.measurements), "generate_s": round(t_gen, 2),
               "write_s": round(t_write, 2),
               "rpc_fit_max_px": max(im.fit_max_error for im in block.images),
               "stages_s": {k: round(v, 2) for k, v in block.timings.items()}}
        rows.append(row)
        print(f"{name:>10}: {row['images']} images, {row['measurements']} measurements, "
              f"generated in {t_gen:.1f} s, written in {t_write:.1f} s, RPC fit error "
              f"<= {row['rpc_fit_max_px']:.1e} px")
    print(json.dumps({"benchmark": "simulate_presets", "results": rows}))


if __name__ == "__main__":
    main()
