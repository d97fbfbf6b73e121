#!/usr/bin/env python3
"""Check-point accuracy against the number of tie points, with the noise of
the tie points and without it: a reproduction of an open defect.

On the simulator's large block (a forward / nadir / backward triplet per
scene, 8 GCPs), the 3D adjustment (every point intersected, no DEM) should
get better or stay as it is when tie points are added. It does with
noise-free tie points; with the simulator's 0.3 px noise (zero mean, white,
the sigma the adjustment assumes) it gets worse from a few thousand points
on, and far worse than the vendor RPCs at 10^5 points. The cause: the affine
correction is evaluated at the measured coordinates, so its linear terms
regress on the measurement's own noise (README, "Known limits"; a fix is on
the branch fix-bias-at-projection).

Usage:
  .venv/bin/python bench/dense_tie_points.py --images 3 --points 30000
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


def run(n_images, n_points):
    from rpcblock.core.accuracy import check_accuracy
    from rpcblock.core.lsq import LsqSettings, PointModel, initial_state, iterate
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.scenario import make_scenario

    settings = LsqSettings(max_iterations=60, tol_plane=1e-6, tol_height=1e-6, tol_bias=1e-7,
                           huber_k=None, precision=False)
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
        result = iterate(prob, sc.dem, np.full(prob.n_points, PointModel.FREE), settings, state,
                         "bundle")
        row[name + "_s"] = round(time.perf_counter() - t0, 2)
        acc = check_accuracy(prob, result.state)
        row[name + "_m"] = [round(acc.rms_plane, 3), round(acc.rms_z, 3)]
        row[name + "_converged"] = bool(result.converged)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=3)
    ap.add_argument("--points", type=int, default=30000)
    args = ap.parse_args(argv)
    rows = []
    for n in (args.points // 100, args.points // 10, args.points):
        row = run(args.images, max(n, 10))
        rows.append(row)
        print(f"{row['tie_points']} tie points: unadjusted {row['unadjusted_m']}, noisy "
              f"{row['noisy_m']}, noise-free {row['noise_free_m']} (plane / height, m)",
              flush=True)
    print(json.dumps({"images": args.images, "points": args.points, "runs": rows}))


if __name__ == "__main__":
    main()
