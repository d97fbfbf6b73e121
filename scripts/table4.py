#!/usr/bin/env python3
"""Check-point accuracy of weak-convergence blocks in the layout of the seed
paper's Table 4: nadir images only, free network and 2, 4, 8 GCPs (paper
layout), fine, SRTM-like and ASTER-like DEMs, planar and planar + L1 (the L1
solution, the paper's estimator), the adaptive method, and the 3D bundle
adjustment reported as failing where it must. Affine bias model,
shift only with one or two GCPs (as rpcblock:geoposition does).

Usage: .venv/bin/python scripts/table4.py [--preset TH-1-like ZY-3-like] [--json out.json]
Prints a Markdown table per preset (RMS in metres, UTM) and one JSON line.
"""

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None):
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.adjust.bundle import IllConditionedError, bundle_adjustment
    from rpcblock.core.adjust.l1 import l1_refinement
    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.data.block import BiasModel, supported_bias_model
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.block import PRESETS, generate, subset
    from rpcblock.core.simulate.scenario import make_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=list(PRESETS))
    ap.add_argument("--gcps", type=int, nargs="+", default=[0, 2, 4, 8])
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args(argv)
    rows = []
    for preset in args.preset:
        t0 = time.perf_counter()
        block = generate(PRESETS[preset]())
        nadir = subset(block, cameras=("NAD",))
        gsd = [c.gsd for c in block.spec.cameras if c.name == "NAD"][0]
        print(f"\n### {preset}: {len(nadir.images)} nadir images, nadir GSD {gsd} m "
              f"(block generated in {time.perf_counter() - t0:.1f} s)\n")
        print("| DEM | GCPs | DEM RMS at check pts | planar X | Y | plane | Z | planar+L1 X | Y | "
              "plane | Z | DEM offset | adaptive plane | Z | bundle |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for dem_name in ("fine", "srtm_like", "aster_like"):
            for n in args.gcps:
                model, _ = supported_bias_model(BiasModel.AFFINE, n)
                sc = make_scenario(nadir, n, dem_name, bias_model=model)
                chk = sc.problem.role == 1
                dem_rms = float(np.sqrt(np.mean((sc.dem.sample(sc.truth[chk, 0], sc.truth[chk, 1])
                                                 - sc.truth[chk, 2]) ** 2)))
                p = planar_adjustment(sc.problem, sc.dem)
                a = check_accuracy(sc.problem, p.state)
                r = l1_refinement(sc.problem, sc.dem, p.state)
                b = check_accuracy(sc.problem, r.state)
                c = check_accuracy(sc.problem, adaptive_adjustment(sc.problem, sc.dem).state)
                try:
                    bundle_adjustment(sc.problem, sc.dem)
                    bundle = "ran (should have refused)"
                except IllConditionedError:
                    bundle = "refused: weak geometry"
                row = {"preset": preset, "dem": dem_name, "gcps": n, "n_check": a.n,
                       "dem_rms_check_m": dem_rms,
                       "planar": {k: getattr(a, k) for k in ("rms_x", "rms_y", "rms_plane", "rms_z")},
                       "l1": {k: getattr(b, k) for k in ("rms_x", "rms_y", "rms_plane", "rms_z")},
                       "adaptive": {k: getattr(c, k) for k in ("rms_x", "rms_y", "rms_plane",
                                                               "rms_z")},
                       "dem_offset_m": float(r.state.dem_bias[0]), "bundle": bundle,
                       "planar_converged": p.converged, "l1_converged": r.converged}
                rows.append(row)
                f = lambda v: f"{v:.2f}"  # noqa: E731
                print(f"| {dem_name} | {n} | {f(dem_rms)} | {f(a.rms_x)} | {f(a.rms_y)} | "
                      f"{f(a.rms_plane)} | {f(a.rms_z)} | {f(b.rms_x)} | {f(b.rms_y)} | "
                      f"{f(b.rms_plane)} | {f(b.rms_z)} | {f(row['dem_offset_m'])} | "
                      f"{f(c.rms_plane)} | {f(c.rms_z)} | {bundle} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    print(json.dumps({"table": "table4", "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
