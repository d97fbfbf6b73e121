#!/usr/bin/env python3
"""Ground control from a reference orthoimage on the slow test's blocks
(tests/core/test_reference_gcps.py): where the GCPs' plane error comes from,
and where the block's heights come from when its only GCPs are reference
GCPs.

For one preset (two passes, three views, scenes of 1,000 pixels and 5 km,
references at 1 x and 4 x the finest image GSD) it prints

* per reference GSD: the plane error RMS (metres, against the simulator's
  per-pixel truth) per view, and the correlation of the errors (east,
  north) of the two passes' nadir views at the same GCP: an error the
  reference itself holds is shared by every image matched against it;
* at 1 x: the check points' RMS (plane / height, metres) with 8 surveyed
  GCPs, with 30 reference GCPs and as a free network, on the SRTM-like DEM
  and on the same DEM with its offset and tilt over the block taken out
  (a plane fitted to its error at the simulator's true points: the oracle
  of a DEM without datum error), and the DEM's own error at the check
  points.

Usage:
  .venv/bin/python bench/reference_gcps.py --preset zy3 [--folder /tmp/refbench]
"""

import argparse
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "tests"))


def _nadir_correlation(gcps, err):
    """Correlation (east, north) of the errors of the first two nadir views
    that measure the same GCP."""
    nad = np.array(["NAD" in i for i in gcps.meas_image_id.tolist()])
    pairs = []
    for p in np.unique(gcps.meas_point_id[nad]).tolist():
        k = np.nonzero((gcps.meas_point_id == p) & nad)[0]
        if k.size >= 2:
            pairs.append((err[k[0]], err[k[1]]))
    a = np.array(pairs)
    return [float(np.corrcoef(a[:, 0, d], a[:, 1, d])[0, 1]) for d in (0, 1)], len(a)


def _without_datum_error(block, dem):
    """``dem`` (core Dem) less the plane (offset and tilt in lon, lat)
    fitted to its error at the block's true points."""
    from rpcblock.core.geometry.dem import Dem
    e = dem.sample(block.true_lon, block.true_lat) - block.true_h
    ok = np.isfinite(e)
    lon0, lat0 = float(np.mean(block.true_lon)), float(np.mean(block.true_lat))
    A = np.c_[np.ones(ok.sum()), block.true_lon[ok] - lon0, block.true_lat[ok] - lat0]
    c = np.linalg.lstsq(A, e[ok], rcond=None)[0]
    gt = dem.geotransform
    rows, cols = np.mgrid[0:dem.heights.shape[0], 0:dem.heights.shape[1]]
    lon = gt[0] + (cols + 0.5) * gt[1]
    lat = gt[3] + (rows + 0.5) * gt[5]
    z = dem.heights - (c[0] + c[1] * (lon - lon0) + c[2] * (lat - lat0))
    return Dem(heights=z, geotransform=gt, crs_wkt=dem.crs_wkt), float(c[0])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=("th1", "zy3"), default="zy3")
    ap.add_argument("--folder", default=None)
    args = ap.parse_args()
    from helpers import reference_block, reference_errors, reference_vs_surveyed
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.matching.reference import match_reference
    folder = args.folder or tempfile.mkdtemp(prefix="refbench")
    b = reference_block(os.path.join(folder, "b"), args.preset, width=1000, factors=(1.0, 4.0),
                        cameras=("FWD", "NAD", "BWD"),
                        scenes=2 if args.preset == "th1" else 3, passes=2,
                        scene_length=5000.0)
    models = {i: read_rpc(p) for i, p in b["paths"]["images"].items()}
    for factor in (1.0, 4.0):
        gcps = match_reference(models, b["paths"]["images"], b["references"][factor], b["dem"])
        err = reference_errors(gcps, b["paths"]["pixel_truth"])
        e2 = np.sum(err ** 2, axis=1)
        print(f"{args.preset} {factor:g} x (reference GSD {gcps.reference_gsd:.2f} m): "
              f"{gcps.point_id.size} GCPs, {e2.size} measurements, plane error RMS "
              f"{np.sqrt(e2.mean()):.3f} m = {np.sqrt(e2.mean()) / gcps.reference_gsd:.3f} x")
        for view in ("FWD", "NAD", "BWD"):
            m = np.array([view in i for i in gcps.meas_image_id.tolist()])
            if m.any():
                print(f"  {view}: {int(m.sum())} measurements, {np.sqrt(e2[m].mean()):.3f} m")
        corr, n = _nadir_correlation(gcps, err)
        print(f"  nadir views of the two passes at {n} GCPs: error correlation east "
              f"{corr[0]:.2f}, north {corr[1]:.2f}")
        if factor != 1.0:
            continue
        plain = b["dem"]
        flat, offset = _without_datum_error(b["block"], plain)
        for name, dem in (("SRTM-like DEM", plain),
                          (f"its offset ({offset:+.2f} m) and tilt taken out", flat)):
            surveyed, reference, free = reference_vs_surveyed(b["block"], gcps, dem=dem)
            blk = b["block"]
            at = {p: k for k, p in enumerate(blk.point_id.tolist())}
            k = np.array([at[p] for p in surveyed.point_ids.tolist()])
            d = dem.sample(blk.survey_lon[k], blk.survey_lat[k]) - blk.survey_h[k]
            print(f"  {name}: check points ({surveyed.n}) plane / height RMS: 8 surveyed "
                  f"GCPs {surveyed.rms_plane:.2f} / {surveyed.rms_z:.2f} m, 30 reference GCPs "
                  f"{reference.rms_plane:.2f} / {reference.rms_z:.2f} m, free network "
                  f"{free.rms_plane:.2f} / {free.rms_z:.2f} m; the DEM's own error "
                  f"{np.sqrt(np.mean(d ** 2)):.2f} m")


if __name__ == "__main__":
    main()
