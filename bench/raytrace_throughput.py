#!/usr/bin/env python3
"""Ray-tracing throughput (image points per second) of rpcblock against GDAL's
RPC transformer with RPC_DEM, on the same points and DEM, in the same run.

The RPC is the QuickBird one of GDAL's autotest (../shared/data); the DEM is a
smooth 400 x 400 synthetic grid over its footprint (EPSG:4326, bilinear). Both
stop at about 1e-4 pixel. Ends with one JSON line of figures.

Usage: .venv/bin/python bench/raytrace_throughput.py [--images 1] [--points 100000 1000000]

``--images N`` spreads each run's points over N images carrying that RPC,
traced one call per image as geoposition traces them (the per-call cost).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from types import SimpleNamespace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=1)
    ap.add_argument("--points", type=int, nargs="+", default=[100_000, 1_000_000])
    args = ap.parse_args(argv)
    n_images = max(args.images, 1)
    from helpers import shared
    from osgeo import gdal
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    from rpcblock.core.geometry.raytrace import RayTraceSettings, trace
    from rpcblock.core.geometry.rpcformats import read_rpc

    gdal.UseExceptions()
    raster = shared("gdal_autotest", "gcore", "rpc.vrt")
    m = read_rpc(raster)
    tmp = tempfile.mkdtemp()
    n = 400
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = m.height_off + 60 * np.sin(2 * np.pi * 2 * X) * np.cos(2 * np.pi * 1.5 * Y)
    lon0, lat1 = m.lon_off - 1.1 * m.lon_scale, m.lat_off + 1.1 * m.lat_scale
    gt = (lon0, 2.2 * m.lon_scale / n, 0, lat1, 0, -2.2 * m.lat_scale / n)
    dem_path = os.path.join(tmp, "dem.tif")
    write_geotiff(dem_path, z, gt)
    dem = Dem.open(dem_path)
    results = []
    for npts in args.points:
        rng = np.random.default_rng(0)
        s = m.samp_off + rng.uniform(-0.9, 0.9, npts) * m.samp_scale
        l = m.line_off + rng.uniform(-0.9, 0.9, npts) * m.line_scale
        t0 = time.perf_counter()
        parts = [trace(m, s[k], l[k], dem, RayTraceSettings(height_tolerance=1e-3))
                 for k in np.array_split(np.arange(npts), n_images)]
        t_ours = time.perf_counter() - t0
        r = SimpleNamespace(**{f: np.concatenate([getattr(p, f) for p in parts])
                               for f in ("lon", "lat", "ok")})
        tr = gdal.Transformer(gdal.Open(raster), None, [
            "METHOD=RPC", f"RPC_DEM={dem_path}", "RPC_DEMINTERPOLATION=bilinear",
            "RPC_PIXEL_ERROR_THRESHOLD=1e-4"])
        pts = np.stack([s + 0.5, l + 0.5, np.zeros(npts)], axis=1)
        t0 = time.perf_counter()
        out, ok = tr.TransformPoints(0, pts.tolist())
        t_gdal = time.perf_counter() - t0
        out = np.array(out)
        ok = np.array(ok, dtype=bool) & r.ok
        d = np.hypot((out[ok, 0] - r.lon[ok]) * 85_000, (out[ok, 1] - r.lat[ok]) * 111_000)
        row = {"points": npts, "images": n_images, "rpcblock_s": round(t_ours, 3),
               "gdal_s": round(t_gdal, 3),
               "rpcblock_pts_per_s": round(npts / t_ours), "gdal_pts_per_s": round(npts / t_gdal),
               "speed_ratio": round(t_gdal / t_ours, 2), "ok_fraction": float(r.ok.mean()),
               "max_diff_m": round(float(d.max()), 5)}
        print(f"{npts:>9} points: rpcblock {row['rpcblock_pts_per_s']:>9} pts/s, GDAL "
              f"{row['gdal_pts_per_s']:>9} pts/s, ratio {row['speed_ratio']}x, "
              f"max difference {row['max_diff_m']} m")
        results.append(row)
    print(json.dumps({"benchmark": "raytrace_throughput", "results": results}))


if __name__ == "__main__":
    main()
