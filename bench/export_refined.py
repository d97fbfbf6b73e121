#!/usr/bin/env python3
"""Writing the refined RPCs of a simulated large block: the step a user waits
for at the end of every adjustment that writes OUTPUT_RPC_FOLDER.

The block is ``large_block(N, M)`` of the simulator (written as RPC-only VRTs,
which are the sources of the refined VRTs). Each image gets a seeded affine
correction of the size an adjustment finds (shifts of a few pixels, linear
terms of a few 1e-4 pixels per pixel), so that every image takes the re-fit
path where its denominators differ. Timed: :func:`export_refined` as a whole
(wall clock and this process's processor time, which a busy machine
inflates less), split by its progress callback into refining (the first
half of the fractions) and writing; the refined models' errors against the adjusted
projection (pixels, RefinedRpc.max_error / rms_error) summarised over the
block.

Usage:
  .venv/bin/python bench/export_refined.py --images 1000 --points 20000
  .venv/bin/python bench/export_refined.py --images 1000 --keep /tmp/block1000 --out /tmp/rpc
The number of tie points only changes the simulation. Ends with one JSON line.
"""

import argparse
import json
import os
import shutil
import tempfile
import time

import numpy as np


def corrections(image_ids, seed=33):
    """image_id -> (e0, e1, e2, f0, f1, f2), pixels and pixels per pixel."""
    rng = np.random.default_rng(seed)
    out = {}
    for image_id in image_ids:
        shift = rng.normal(0.0, 3.0, 2)
        linear = rng.normal(0.0, 2e-4, 4)
        out[image_id] = np.array([shift[0], linear[0], linear[1], shift[1], linear[2], linear[3]])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--keep", help="simulate the block into this folder once and reuse it")
    ap.add_argument("--out", help="write the refined RPCs here (kept) instead of a temporary folder")
    args = ap.parse_args(argv)
    from rpcblock.core.geometry.rpcformats import image_list, read_rpc
    from rpcblock.core.products.export import export_refined
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.output import write_block

    folder = args.keep or tempfile.mkdtemp(prefix="rpcblock-export-")
    t0 = time.perf_counter()
    if not os.path.exists(os.path.join(folder, "images")):
        write_block(generate(large_block(args.images, args.points), with_dems=False), folder)
    t_sim = time.perf_counter() - t0
    paths, _ = image_list(os.path.join(folder, "images"))
    models = {m.image_id: m for m in (read_rpc(p) for p in paths)}
    params = corrections(sorted(models))
    out = args.out or tempfile.mkdtemp(prefix="rpcblock-export-out-")
    marks = {}

    def progress(fraction):
        if fraction >= 0.5 and "refined" not in marks:
            marks["refined"] = time.perf_counter()
        return False
    t0, c0 = time.perf_counter(), time.process_time()
    written = export_refined(models, params, out, {i: models[i].source for i in models},
                             progress=progress)
    t_all, c_all = time.perf_counter() - t0, time.process_time() - c0
    t_refine = marks.get("refined", t0 + t_all) - t0
    refined = [written[i][0] for i in sorted(written)]
    methods = {}
    for r in refined:
        methods[r.method] = methods.get(r.method, 0) + 1
    worst = max(r.max_error for r in refined)
    rms = float(np.sqrt(np.mean([r.rms_error ** 2 for r in refined])))
    if not args.out:
        shutil.rmtree(out, ignore_errors=True)
    if not args.keep:
        shutil.rmtree(folder, ignore_errors=True)
    print(f"{len(refined)} images: refined RPCs written in {t_all:.2f} s (refining "
          f"{t_refine:.2f} s, writing {t_all - t_refine:.2f} s; {c_all:.2f} s of processor time); re-fit error max {worst:.3g} px, "
          f"RMS {rms:.3g} px")
    print(json.dumps({"benchmark": "export_refined", "images": len(refined),
                      "simulate_s": round(t_sim, 1), "export_s": round(t_all, 3), "export_cpu_s": round(c_all, 3),
                      "refine_s": round(t_refine, 3), "write_s": round(t_all - t_refine, 3),
                      "max_error_px": worst, "rms_error_px": rms, "methods": methods}))


if __name__ == "__main__":
    main()
