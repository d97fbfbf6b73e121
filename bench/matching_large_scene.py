#!/usr/bin/env python3
"""Matching memory on large scenes: ``match_block`` on N images of SIZE x
SIZE pixels that show one texture, each shifted by (13, -9) pixels from the
last, with the same RPCs (a pure vendor bias of that shift), over a flat DEM.

The first image is a tiled, DEFLATE-compressed 8-bit GeoTIFF written block by
block (smoothed seeded noise); the others are VRTs that read it shifted, so
the disk holds one image. The matcher reads windows through GDAL, so its
peak memory should not grow with SIZE; the matches must find the shift.

Usage:
  .venv/bin/python bench/matching_large_scene.py --images 2 --points 100 --size 10000
  .venv/bin/python bench/matching_large_scene.py --images 2 --points 300 --size 30000
Ends with one JSON line: pairs, megapixels, seconds (writing, matching),
this process's peak resident memory (MB), matches and their largest and RMS
error against the known shift (pixels), the coverage (cells of the pairs and
the share that kept a point) and, from a matcher that reports them, the
megapixels given to SIFT and the cells that needed a wider window.
"""

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time

import numpy as np

SHIFT = (13, -9)            # pixels of image k+1 = pixels of image k moved by this
GSD_M = 0.5


def _high_water_mb():
    """This process's peak resident memory so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rpc_metadata(size, lon0=5.0, lat0=44.0):
    """GDAL RPC-domain metadata of a near-vertical image of ``size`` pixels
    with GSD_M metres pixels: sample east, line south; heights move the
    sample by 0.01 px per metre (degrees, metres above the ellipsoid)."""
    half = size / 2.0
    num_s = [0.0] * 20
    num_l = [0.0] * 20
    den = [1.0] + [0.0] * 19
    num_s[1], num_s[3] = 1.0, 0.01 * 500.0 / half
    num_l[2] = -1.0
    fmt = lambda c: " ".join(f"{v:.12e}" for v in c)  # noqa: E731
    return {"LINE_OFF": str(half), "SAMP_OFF": str(half), "LAT_OFF": str(lat0),
            "LONG_OFF": str(lon0), "HEIGHT_OFF": "0", "LINE_SCALE": str(half),
            "SAMP_SCALE": str(half),
            "LAT_SCALE": str(half * GSD_M / 110950.0),
            "LONG_SCALE": str(half * GSD_M / (111320.0 * np.cos(np.radians(lat0)))),
            "HEIGHT_SCALE": "500", "LINE_NUM_COEFF": fmt(num_l), "LINE_DEN_COEFF": fmt(den),
            "SAMP_NUM_COEFF": fmt(num_s), "SAMP_DEN_COEFF": fmt(den)}


def write_texture(path, size, seed=3, block=1024):
    """The first image: smoothed seeded noise, written block by block."""
    import cv2
    from osgeo import gdal
    gdal.UseExceptions()
    ds = gdal.GetDriverByName("GTiff").Create(
        path, size, size, 1, gdal.GDT_Byte,
        options=["TILED=YES", "COMPRESS=DEFLATE", "BIGTIFF=YES", "BLOCKXSIZE=512",
                 "BLOCKYSIZE=512"])
    ds.SetMetadata(rpc_metadata(size), "RPC")
    band = ds.GetRasterBand(1)
    for y in range(0, size, block):
        for x in range(0, size, block):
            h, w = min(block, size - y), min(block, size - x)
            rng = np.random.default_rng((seed, y, x))
            noise = rng.integers(0, 256, (h + 16, w + 16), dtype=np.uint8)
            smooth = cv2.GaussianBlur(noise, (0, 0), 3.0)
            lo, hi = np.percentile(smooth, [1, 99])
            tile = np.clip((smooth - lo) * (255.0 / max(hi - lo, 1.0)), 0, 255)
            band.WriteArray(tile[8:8 + h, 8:8 + w].astype(np.uint8), x, y)
    ds.FlushCache()
    ds = None


def write_shifted(path, source, size, k):
    """Image k: a VRT of the first image moved by k * SHIFT, same RPCs."""
    from osgeo import gdal
    dx, dy = k * SHIFT[0], k * SHIFT[1]
    ds = gdal.Translate(path, source, format="VRT",
                        srcWin=[-dx, -dy, size, size])
    ds.SetMetadata(rpc_metadata(size), "RPC")
    ds = None


def flat_dem(path, size):
    from rpcblock.core.geometry.dem import write_geotiff
    half = size / 2.0 * GSD_M
    dlat = 1.6 * half / 110950.0
    dlon = 1.6 * half / (111320.0 * np.cos(np.radians(44.0)))
    n = 200
    write_geotiff(path, np.zeros((n, n)), (5.0 - dlon, 2 * dlon / n, 0.0, 44.0 + dlat, 0.0,
                                           -2 * dlat / n))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=2)
    ap.add_argument("--points", type=int, default=100, help="points per pair")
    ap.add_argument("--size", type=int, default=10000, help="image width and height (pixels)")
    args = ap.parse_args(argv)
    if args.images < 2:
        sys.exit("--images must be at least 2")
    from rpcblock.core.geometry.dem import Dem, VerticalReference
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.matching.tiepoints import MatchSettings, match_block

    folder = tempfile.mkdtemp(prefix="rpcblock-large-")
    try:
        t0 = time.perf_counter()
        first = os.path.join(folder, "img0.tif")
        write_texture(first, args.size)
        paths = {"img0": first}
        for k in range(1, args.images):
            paths[f"img{k}"] = os.path.join(folder, f"img{k}.vrt")
            write_shifted(paths[f"img{k}"], first, args.size, k)
        flat_dem(os.path.join(folder, "dem.tif"), args.size)
        t_write = time.perf_counter() - t0
        before = _high_water_mb()
        models = {i: read_rpc(p) for i, p in paths.items()}
        dem = Dem.open(os.path.join(folder, "dem.tif"), VerticalReference.ELLIPSOID)
        t0 = time.perf_counter()
        imp, _, reports = match_block(models, paths, dem,
                                      MatchSettings(points_per_pair=args.points))
        t_match = time.perf_counter() - t0
        peak = _high_water_mb()
        # Each track's pixels against the known shift from its first image.
        errors = []
        first_of = {}
        for p, i, s, l in zip(imp.point_id.tolist(), imp.image_id.tolist(), imp.sample,
                              imp.line):
            k = int(i[3:])
            if p not in first_of:
                first_of[p] = (k, s, l)
                continue
            k0, s0, l0 = first_of[p]
            errors.append(np.hypot(s - (s0 + (k - k0) * SHIFT[0]),
                                   l - (l0 + (k - k0) * SHIFT[1])))
        errors = np.array(errors) if errors else np.full(1, np.nan)

        def total(field):
            """A PairReport field summed over the pairs (None from a matcher
            that does not report it, so that this script measures it too)."""
            if not all(hasattr(r, field) for r in reports):
                return None
            return int(sum(getattr(r, field) for r in reports))
        cells, kept = total("cells"), total("kept")
        detected = total("detected_px")
        out = {"bench": "matching_large_scene", "images": args.images,
               "points_per_pair": args.points, "size_px": args.size,
               "pairs": len(reports), "megapixels": round(args.images * args.size ** 2 / 1e6, 1),
               "write_s": round(t_write, 1), "match_s": round(t_match, 1),
               "peak_memory_mb": round(peak, 1), "memory_before_matching_mb": round(before, 1),
               "tracks": int(np.unique(imp.point_id).size), "measurements": int(imp.sample.size),
               "max_error_px": round(float(np.max(errors)), 3),
               "rms_error_px": round(float(np.sqrt(np.mean(errors ** 2))), 3),
               "cells": cells, "cells_with_point": round(kept / max(cells, 1), 3),
               "detected_megapixels": None if detected is None else round(detected / 1e6, 2),
               "wider_windows": total("wider"), "textureless_cells": total("textureless")}
        print(f"{args.images} images of {args.size} x {args.size} px: {out['tracks']} tracks in "
              f"{t_match:.1f} s, peak memory {peak:.0f} MB, error to the known shift "
              f"{out['rms_error_px']} px RMS")
        print(json.dumps(out))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
