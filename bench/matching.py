#!/usr/bin/env python3
"""Tie-point matching (rpcblock:matchtiepoints' core) on a rendered simulated
block: pairs, megapixels, seconds, peak memory, and two ratios to OpenCV's
bare SIFT detection and description: on the same tiles (every window the
matcher gave SIFT, recorded during the run and detected again alone), and
over the same images once, in tiles of 96 pixels (the matcher's window before
it detected by need: the yardstick of the earlier figures). Also the
coverage (share of the pairs' cells that kept a point) and the accuracy: each
measurement after a track's first against where the simulator's true camera
sees that track's true ground point (RMS of those within 1 px, and the share
of tracks right to 1 px in every image).

The block is TH-1-like, three views, two passes, 1,000-pixel-wide images
(12 images); ``--images N`` keeps the first N, ``--points M`` is
POINTS_PER_PAIR. Ends with one JSON line.

Usage: .venv/bin/python bench/matching.py [--images 12] [--points 100]
"""

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from dataclasses import replace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

#: Side (pixels) of the tiles in which bare SIFT goes over each image once.
OPENCV_TILE = 96


def truth_errors(block, imp):
    """Per measurement after a track's first, its distance (pixels) to
    where the true camera of its image sees the track's true ground point
    (the first measurement's ray on the true terrain); and the share of
    tracks whose every measurement is within 1 px."""
    import numpy as np
    from rpcblock.core.simulate.render import trace_on_terrain
    cams = {im.image_id: im.true_camera for im in block.images}
    ground, err, wrong = {}, [], set()
    for p, i, s, l in zip(imp.point_id.tolist(), imp.image_id.tolist(), imp.sample, imp.line):
        if p not in ground:
            lon, lat = trace_on_terrain(cams[i], block.terrain, np.array([s]), np.array([l]))
            ground[p] = (lon, lat, block.terrain.height(lon, lat))
            continue
        ts, tl = cams[i].ground_to_image(*ground[p])
        err.append(float(np.hypot(s - ts[0], l - tl[0])))
        if err[-1] > 1.0:
            wrong.add(p)
    return np.array(err), 1.0 - len(wrong) / max(len(ground), 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=12)
    ap.add_argument("--points", type=int, default=100)
    args = ap.parse_args(argv)
    import cv2
    import numpy as np
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.matching.tiepoints import ImagePixels, MatchSettings, match_block
    from rpcblock.core.simulate.block import PassSpec, generate, subset, th1_like
    from rpcblock.core.simulate.output import write_block

    s = th1_like()
    spec = replace(s, cameras=tuple(replace(c, width=1000) for c in s.cameras),
                   scene_length=5000.0, passes=(PassSpec("P1", -4000.0), PassSpec("P2", 4000.0)),
                   dems=tuple(d for d in s.dems if d.name == "srtm_like"))
    t0 = time.perf_counter()
    block = generate(spec)
    ids = sorted(im.image_id for im in block.images)[:args.images]
    block = subset(block, image_ids=ids)
    folder = tempfile.mkdtemp(prefix="rpcblock-bench-")
    paths = write_block(block, os.path.join(folder, "b"), render_pixels=True)["images"]
    t_render = time.perf_counter() - t0
    models = {i: read_rpc(p) for i, p in paths.items()}
    z, gt, _ = block.dems["srtm_like"]
    dem = Dem(heights=z, geotransform=gt, crs_wkt="")
    settings = MatchSettings(points_per_pair=args.points)
    tiles = []
    import rpcblock.core.matching.tiepoints as matching
    real_cv2 = matching._cv2

    class Recorder:
        """SIFT that keeps a copy of every image it is given."""

        def __init__(self, sift):
            self.sift = sift

        def detectAndCompute(self, image, mask):
            tiles.append(image.copy())
            return self.sift.detectAndCompute(image, mask)

    class Cv2:
        def __getattr__(self, name):
            return getattr(cv2, name)

        def SIFT_create(self, *a, **kw):
            return Recorder(cv2.SIFT_create(*a, **kw))
    matching._cv2 = lambda: Cv2()
    t0 = time.perf_counter()
    try:
        imp, _, reports = match_block(models, paths, dem, settings)
    finally:
        matching._cv2 = real_cv2
    t_match = time.perf_counter() - t0
    sift = cv2.SIFT_create()
    t0 = time.perf_counter()
    for tile in tiles:
        sift.detectAndCompute(tile, None)
    t_same = time.perf_counter() - t0
    # OpenCV alone: SIFT over every image once, in tiles.
    sift = cv2.SIFT_create()
    t0 = time.perf_counter()
    mp = 0.0
    for i, p in paths.items():
        px = ImagePixels(p)
        mp += px.width * px.height / 1e6
        w = OPENCV_TILE
        for y in range(0, px.height, w):
            for x in range(0, px.width, w):
                a, _ = px.window(x, y, w, w)
                if a is not None:
                    sift.detectAndCompute(a, None)
    t_sift = time.perf_counter() - t0
    err, right = truth_errors(block, imp)
    good = err[err <= 1.0]
    big = [r for r in reports if r.cells >= 0.8 * args.points]

    def total(field):
        """A PairReport field summed over the pairs (None from a matcher
        that does not report it, so that this script measures it too)."""
        if not all(hasattr(r, field) for r in reports):
            return None
        return int(sum(getattr(r, field) for r in reports))
    out = {"bench": "matching", "images": len(paths), "points_per_pair": args.points,
           "pairs": len(reports), "megapixels": round(mp, 2), "render_s": round(t_render, 1),
           "match_s": round(t_match, 1), "opencv_sift_s": round(t_sift, 2),
           "ratio_to_opencv": round(t_match / max(t_sift, 1e-9), 1),
           "sift_same_tiles_s": round(t_same, 2), "tiles": len(tiles),
           "tile_megapixels": round(sum(t.size for t in tiles) / 1e6, 2),
           "ratio_to_opencv_same_tiles": round(t_match / max(t_same, 1e-9), 2),
           "tracks": int(sum(imp.track_lengths)), "measurements": int(imp.point_id.size),
           "cells": sum(r.cells for r in reports), "kept": sum(r.kept for r in reports),
           "cells_with_point": round(sum(r.kept for r in reports)
                                     / max(sum(r.cells for r in reports), 1), 3),
           "cells_with_point_large_overlaps_min": round(min(
               (r.kept / r.cells for r in big), default=float("nan")), 3),
           "wider_windows": total("wider"), "textureless_cells": total("textureless"),
           "rms_error_px": round(float(np.sqrt(np.mean(good ** 2))), 4) if good.size else None,
           "tracks_right": round(right, 4),
           "peak_memory_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    print(f"{out['pairs']} pairs, {out['tracks']} tracks in {t_match:.1f} s; OpenCV SIFT alone "
          f"{t_sift:.2f} s over the images, {t_same:.2f} s on the matcher's {len(tiles)} tiles",
          file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
