#!/usr/bin/env python3
"""How long a cancellation request takes to stop the planar adjustment and
one structured L1 program on a simulated large block: the request is made at
several moments after the start (a progress callback that turns True), the
time from the request to the CancelledError is printed.

Usage:
  .venv/bin/python bench/cancel_latency.py --images 1000 --points 100000
Ends with one JSON line.
"""

import argparse
import json
import time

import numpy as np


def main(argv=None):
    from rpcblock.core.adjust.ipm import PointColumns, solve_l1_structured
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.adjust.l1 import _Frame, _program
    from rpcblock.core.adjust.planar import PlanarSettings, planar_adjustment
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.errors import CancelledError
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.scenario import make_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=300)
    ap.add_argument("--points", type=int, default=30_000)
    args = ap.parse_args(argv)
    sc = make_scenario(generate(large_block(args.images, args.points)), 8, "srtm_like")
    prob, dem = sc.problem, sc.dem
    state0, _ = initial_state(prob, dem)
    t0 = time.perf_counter()
    fast = PlanarSettings(IterationSettings(precision=False))
    planar = planar_adjustment(prob, dem, fast, state0)
    t_planar = time.perf_counter() - t0
    out = {"benchmark": "cancel_latency", "images": prob.n_images, "measurements": prob.n_obs,
           "planar_s": round(t_planar, 2), "planar_latency_s": [], "l1_program_latency_s": []}
    for frac in (0.11, 0.29, 0.47, 0.63, 0.87):
        ask = time.perf_counter() + frac * t_planar
        try:
            planar_adjustment(prob, dem, fast, state0,
                              progress=lambda f: time.perf_counter() >= ask)
        except CancelledError:
            out["planar_latency_s"].append(round(time.perf_counter() - ask, 3))
    active = list(prob.bias_model.active)
    G, b = _program(prob, dem, planar.state, _Frame(planar.state.lon, planar.state.lat), 1,
                    prob.obs_sigma(), active)
    points = PointColumns(prob.n_images * len(active), prob.n_points, 3, len(active))
    bound = np.full(G.shape[1], 2.0)
    t0 = time.perf_counter()
    solve_l1_structured(G, b, -bound, bound, points, tol=1e-6)
    t_lp = time.perf_counter() - t0
    out["l1_program_s"] = round(t_lp, 2)
    for frac in (0.13, 0.41, 0.77):
        ask = time.perf_counter() + frac * t_lp
        try:
            solve_l1_structured(G, b, -bound, bound, points, tol=1e-6,
                                should_stop=lambda: time.perf_counter() >= ask)
        except CancelledError:
            out["l1_program_latency_s"].append(round(time.perf_counter() - ask, 3))
    print(f"{out['images']} images, {out['measurements']} measurements: planar {t_planar:.1f} s, "
          f"stopped {out['planar_latency_s']} s after the request; one L1 program {t_lp:.1f} s, "
          f"stopped {out['l1_program_latency_s']} s after the request")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
