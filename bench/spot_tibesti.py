#!/usr/bin/env python3
"""The real SPOT-7 pair of ../shared/data/spot_tibesti as a free network:
iterations, tie residuals before and after, the datum shift at the vendor's
conversion points, and the time of each method.

The DIMAP RPCs are read without pixels, the MMVII tie points imported, the
DEM is flat at the block's mean height (none comes with the pair). Before:
the vendor's intersection (biases held at zero). Datum shift: per image,
the largest ground offset of the adjusted model at the 18 conversion points;
block: that of the two images' mean. Ends with one JSON line.

Usage: .venv/bin/python bench/spot_tibesti.py [--images 2] [--points 115109] [--seed 1]
"""

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=2, help="the pair has 2 (1A, 1B)")
    ap.add_argument("--points", type=int, default=115109, help="tie points drawn (seeded)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    if args.images != 2:
        ap.error("the SPOT-7 pair has 2 images")
    from helpers import shared
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.adjust.bundle import bundle_adjustment
    from rpcblock.core.adjust.kernel import IterationSettings, PointModel
    from rpcblock.core.adjust.start import initial_state, vendor_solution
    from rpcblock.core.data.block import BiasModel, Sigmas, build_problem, to_pixel_params
    from rpcblock.core.data.importers import read_multiple_points
    from rpcblock.core.data.intake import admit
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.accuracy import ground_shift

    images = ("PMUL-SPOT_1A", "PMUL-SPOT_1B")
    t0 = time.perf_counter()
    models = {i: read_rpc(shared("spot_tibesti", f"RPC_{i[-2:]}.xml"), i) for i in images}
    imp = read_multiple_points([shared("spot_tibesti", f"{i}.tif.csv") for i in images])
    ids = np.unique(imp.point_id)
    if args.points < ids.size:
        pick = np.random.default_rng(args.seed).choice(ids, args.points, replace=False)
        sel = np.isin(imp.point_id, pick)
    else:
        sel = np.ones(imp.point_id.size, bool)
    meas = Measurements.from_rows(imp.point_id[sel], imp.image_id[sel], imp.sample[sel],
                                  imp.line[sel])
    intake = admit(models, meas)
    problem = build_problem(intake.models, intake.meas, {}, {}, BiasModel.AFFINE,
                            Sigmas(dem=50.0))
    t_read = time.perf_counter() - t0
    m = models[images[0]]
    dem = Dem(heights=np.full((200, 200), 1340.0), crs_wkt="", path="flat",
              geotransform=(m.lon_off - 1.0, 0.01, 0.0, m.lat_off + 1.0, 0.0, -0.01))
    start, _ = initial_state(problem, dem)
    before = vendor_solution(problem, dem, np.full(problem.n_points, PointModel.FREE), start,
                             IterationSettings())

    def rms(r):
        return float(np.sqrt(np.mean(r.residuals[~r.flagged] ** 2)))

    def shifts(r):
        params = to_pixel_params(problem, r.state.bias)
        d = []
        for j, image_id in enumerate(problem.image_ids):
            v = np.array([[float(x) for x in row.split()[1:6]] for row in open(
                shared("spot_tibesti", f"verif_{image_id[-2:]}.txt")) if row.startswith("<Pt>")])
            d.append(ground_shift(problem.rpcs[j], params[j], v[:, 2], v[:, 3], v[:, 4]))
        return [float(np.max(np.hypot(*x.T))) for x in d], \
            float(np.max(np.hypot(*(0.5 * (d[0] + d[1])).T)))

    out = {"bench": "spot_tibesti", "images": problem.n_images, "points": problem.n_points,
           "measurements": problem.n_obs, "read_s": round(t_read, 2),
           "tie_rms_px_before": round(rms(before), 4)}
    for name, run in (("bundle", bundle_adjustment), ("adaptive", adaptive_adjustment)):
        t = time.perf_counter()
        r = run(problem, dem, state=start)
        dt = time.perf_counter() - t
        per_image, block = shifts(r)
        out[name] = {"converged": bool(r.converged), "iterations": r.iterations,
                     "tie_rms_px": round(rms(r), 4),
                     "rms_px_all": round(float(np.sqrt(np.mean(r.residuals ** 2))), 4),
                     "flagged": int(r.flagged.sum()),
                     "datum_shift_m": [round(v, 3) for v in per_image],
                     "block_shift_m": round(block, 3), "seconds": round(dt, 1)}
        print(f"{name}: {r.reason}; {r.iterations} iterations, tie RMS {rms(before):.3f} -> "
              f"{rms(r):.3f} px, datum shift {per_image[0]:.2f} / {per_image[1]:.2f} m "
              f"(block {block:.3f} m), {dt:.1f} s", file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
