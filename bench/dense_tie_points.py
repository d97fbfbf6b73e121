#!/usr/bin/env python3
"""Check-point accuracy against the number of tie points, with the noise of
the tie points and without it: the check of a fixed defect.

On the simulator's large block (a forward / nadir / backward triplet per
scene, 8 GCPs), the 3D adjustment (every point intersected, no DEM) must get
better or stay as it is when tie points are added, with the simulator's
0.3 px noise (zero mean, white, the sigma the adjustment assumes) as without
it. It got worse from a few thousand points on, and far worse than the
vendor RPCs at 10^5 points, while the affine correction was evaluated at the
measured coordinates: its linear terms regressed on the measurement's own
noise. It is now evaluated at the RPC's projection (core/data/block.py; docs/limitations.md,
for the figures before and after).

Usage:
  .venv/bin/python bench/dense_tie_points.py --images 3 --points 30000 [--method planar]
(runs M/100, M/10 and M tie points). Ends with one JSON line: per count, the
check-point RMS (plane / height, metres, UTM) unadjusted, adjusted on noisy
and on noise-free tie points, and the seconds of each adjustment.
"""

import argparse
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "tests"))


def _adjust(method, prob, dem, state, settings):
    """One adjustment of ``prob``: the 3D adjustment with every point
    intersected and no DEM ("bundle"), or geoposition's planar (METHOD 0) or
    adaptive (METHOD 3, default settings) adjustment, which weigh the DEM."""
    from rpcblock.core.adjust.kernel import PointModel, iterate
    if method == "planar":
        from rpcblock.core.adjust.planar import planar_adjustment
        return planar_adjustment(prob, dem, state=state)
    if method == "adaptive":
        from rpcblock.core.adjust.adaptive import adaptive_adjustment
        return adaptive_adjustment(prob, dem, state=state)
    return iterate(prob, dem, np.full(prob.n_points, PointModel.FREE), settings, state, "bundle")


def run(n_images, n_points, method="bundle"):
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.scenario import make_scenario

    settings = IterationSettings(max_iterations=60, tol_plane=1e-6, tol_height=1e-6,
                                 tol_bias=1e-7, huber_k=None, precision=False)
    block = generate(large_block(n_images, n_points))
    sc = make_scenario(block, 8, "srtm_like")
    from helpers import true_pixels

    problem = sc.problem
    true_px = true_pixels(block, problem)
    tie = problem.role[problem.obs_point] == 2
    clean = replace(problem, sample=np.where(tie, true_px[:, 0], problem.sample),
                    line=np.where(tie, true_px[:, 1], problem.line))
    start, _ = initial_state(problem, sc.dem)
    row = {"tie_points": int(np.sum(problem.role == 2)), "measurements": int(problem.n_obs)}
    acc = check_accuracy(problem, start)
    row["unadjusted_m"] = [round(acc.rms_plane, 3), round(acc.rms_z, 3)]
    for name, prob, state in (("noisy", problem, start),
                              ("noise_free", clean, initial_state(clean, sc.dem)[0])):
        t0 = time.perf_counter()
        result = _adjust(method, prob, sc.dem, state, settings)
        row[name + "_s"] = round(time.perf_counter() - t0, 2)
        acc = check_accuracy(prob, result.state)
        row[name + "_m"] = [round(acc.rms_plane, 3), round(acc.rms_z, 3)]
        row[name + "_converged"] = bool(result.converged)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=3)
    ap.add_argument("--points", type=int, default=30000)
    ap.add_argument("--method", choices=("bundle", "planar", "adaptive"), default="bundle",
                    help="bundle: 3D, no DEM (default); planar and adaptive weigh the DEM heights")
    args = ap.parse_args(argv)
    rows = []
    for n in (args.points // 100, args.points // 10, args.points):
        row = run(args.images, max(n, 10), args.method)
        rows.append(row)
        print(f"{row['tie_points']} tie points: unadjusted {row['unadjusted_m']}, noisy "
              f"{row['noisy_m']}, noise-free {row['noise_free_m']} (plane / height, m)",
              flush=True)
    print(json.dumps({"images": args.images, "points": args.points, "method": args.method,
                      "runs": rows}))


if __name__ == "__main__":
    main()
