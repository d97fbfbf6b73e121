#!/usr/bin/env python3
"""Every real data set of ../shared/data run end to end as delivered, through
qgis_process, with each method; prints one table (markdown).

The sets (what each lacks is made as plainly as possible and said so):

* ``spot7``: the SPOT-7 Tibesti pair, DIMAP RPCs without pixels wrapped by
  rpcblock:rpcraster, its 115,109 MMVII tie points imported by
  rpcblock:importmeasurements; no DEM comes with it: a flat one at 1,340 m.
* ``ventoux``: the Pleiades Mont Ventoux crops (.geom RPCs) and the SRTM tile
  (EGM96), tie points from rpcblock:matchtiepoints.
* ``giza``: the Pleiades Giza crops; no DEM comes with them: a flat one at
  80 m (near the plateau), tie points matched.
* ``s2p``: the Pleiades pair with crop RPCs and its DSM, tie points matched.
* ``quickbird``: one QuickBird image (gdal_autotest's rpc.vrt, an RPC-only
  VRT of its size) on a smooth synthetic DEM, with 12 simulated GCPs and 6
  check points measured through the vendor RPC plus a seeded bias (a shift
  of a few pixels and 0.3 px noise).

Columns: rc of the geoposition run (and of the step before it when that
failed), the warnings it logged, RMS_PX (pixels, accepted measurements),
the datum shift (metres: the largest ground offset of the adjusted model at
the image centres, at HEIGHT_OFF: for a free network how far the block
moved from the vendor's position), the check points' RMS in plane where
there are some, and the wall time of the geoposition run (seconds, on a
shared machine: indicative only).

Usage: source scripts/env.sh && .venv/bin/python scripts/realdata_table.py
       [--sets spot7,ventoux,...] [--methods 0,1,2,3] [--work DIR] [--markdown FILE]
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

METHODS = {0: "planar", 1: "planar + L1", 2: "bundle", 3: "adaptive"}
SETS = ("spot7", "ventoux", "giza", "s2p", "quickbird")


#: Seconds a run may take before it is stopped and tabled as a timeout.
TIMEOUT = 900


def qgis_process(profile, alg, *args):
    """(rc, results or None, log dict, stderr tail, seconds) of one run; a
    run beyond TIMEOUT seconds is stopped (rc "timeout")."""
    from helpers import qgis_process_run
    t0 = time.perf_counter()
    try:
        out = qgis_process_run(profile, "run", alg, "--", *args, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        return "timeout", None, {}, [f"stopped after {TIMEOUT} s"], time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    try:
        doc = json.loads(out.stdout)
    except ValueError:
        doc = {}
    return (out.returncode, doc.get("results") if out.returncode == 0 else None,
            doc.get("log") or {}, out.stderr.strip().splitlines()[-1:] or [""], seconds)


def flat_dem(path, lon, lat, height, half=1.0):
    """A flat DEM of ``height`` metres above the ellipsoid around (lon, lat)."""
    from rpcblock.core.geometry.dem import write_geotiff
    write_geotiff(path, np.full((200, 200), float(height)),
                  (lon - half, 2 * half / 200, 0.0, lat + half, 0.0, -2 * half / 200))
    return path


def prepare_spot7(profile, work):
    from helpers import shared
    rc, res, _, err, _ = qgis_process(
        profile, "rpcblock:rpcraster", f"FILES={shared('spot_tibesti', 'RPC_1A.xml')}",
        f"FILES={shared('spot_tibesti', 'RPC_1B.xml')}", "IMAGE_IDS=PMUL-SPOT_1A,PMUL-SPOT_1B",
        f"OUTPUT_FOLDER={work / 'images'}")
    if rc:
        return None, f"rpcraster rc {rc}: {err[0]}"
    rc, res, _, err, _ = qgis_process(
        profile, "rpcblock:importmeasurements", "FORMAT=0",
        f"FILES={shared('spot_tibesti', 'PMUL-SPOT_1A.tif.csv')}",
        f"FILES={shared('spot_tibesti', 'PMUL-SPOT_1B.tif.csv')}",
        f"OUTPUT={work / 'tie.csv'}")
    if rc:
        return None, f"importmeasurements rc {rc}: {err[0]}"
    images = sorted(str(p) for p in (work / "images").glob("*.vrt"))
    from rpcblock.core.geometry.rpcformats import read_rpc
    m = read_rpc(images[0])
    return {"images": images, "measurements": str(work / "tie.csv"),
            "dem": flat_dem(str(work / "flat.tif"), m.lon_off, m.lat_off, 1340.0),
            "extra": ["DEM_VERTICAL=0", "DEM_SIGMA=50"]}, ""


def prepare_matched(profile, work, images, dem, extra=()):
    """Tie points matched on ``images`` over ``dem``."""
    rc, res, _, err, _ = qgis_process(
        profile, "rpcblock:matchtiepoints", *[f"IMAGES={p}" for p in images], f"DEM={dem}",
        "POINTS_PER_PAIR=300", f"OUTPUT_MEASUREMENTS={work / 'tie.csv'}")
    if rc:
        return None, f"matchtiepoints rc {rc}: {err[0]}"
    return {"images": list(images), "measurements": str(work / "tie.csv"), "dem": dem,
            "extra": list(extra) + ["DEM_SIGMA=10"]}, ""


def prepare_ventoux(profile, work):
    from helpers import shared
    images = [shared("shareloc", "phr_ventoux_2013", n + ".tif")
              for n in ("left_image", "right_image")]
    return prepare_matched(profile, work, images,
                           shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt"))


def prepare_giza(profile, work):
    from helpers import shared
    images = [shared("shareloc", "phr_gizeh", n + ".tif") for n in ("img1", "img2")]
    dem = flat_dem(str(work / "flat.tif"), 31.13, 29.98, 80.0, half=0.5)
    return prepare_matched(profile, work, images, dem, ["DEM_VERTICAL=0"])


def prepare_s2p(profile, work):
    from helpers import shared
    images = [shared("s2p_pair", n) for n in ("img_01.tif", "img_02.tif")]
    return prepare_matched(profile, work, images, shared("s2p_pair", "dsm.tif"),
                           ["DEM_VERTICAL=0"])


def prepare_quickbird(profile, work, seed=29):
    """One image, 12 GCPs and 6 check points measured through the vendor
    RPC with a bias of a few pixels (seeded)."""
    from osgeo import gdal, ogr, osr
    from helpers import shared, write_rpc_vrt
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    from rpcblock.core.geometry.rpcformats import read_rpc
    source = shared("gdal_autotest", "gcore", "rpc.vrt")
    rpc = read_rpc(source)
    image = str(work / "quickbird.vrt")
    size = (int(2 * abs(rpc.samp_scale)), int(2 * abs(rpc.line_scale)))
    write_rpc_vrt(image, dict(gdal.Open(source).GetMetadata("RPC")), size)
    rng = np.random.default_rng(seed)
    lon0, lat0 = rpc.lon_off - abs(rpc.lon_scale), rpc.lat_off - abs(rpc.lat_scale)
    n = 150
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = rpc.height_off + 30.0 * np.sin(3 * X) * np.cos(2 * Y)
    dem_path = str(work / "dem.tif")
    write_geotiff(dem_path, z, (lon0, 2 * abs(rpc.lon_scale) / n, 0,
                                lat0 + 2 * abs(rpc.lat_scale), 0, -2 * abs(rpc.lat_scale) / n))
    dem = Dem.open(dem_path)
    s = rng.uniform(0.1, 0.9, 18) * size[0]
    line = rng.uniform(0.1, 0.9, 18) * size[1]
    loc = rpc.localize(s, line, np.full(18, rpc.height_off))
    h = dem.sample(loc.lon, loc.lat)
    ps, pl = rpc.project(loc.lon, loc.lat, h)
    bias = rng.normal(0.0, 3.0, 2)
    ms = ps + bias[0] + rng.normal(0, 0.3, 18)
    ml = pl + bias[1] + rng.normal(0, 0.3, 18)
    with open(work / "measurements.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point_id", "image_id", "sample", "line"])
        for k in range(18):
            w.writerow([f"Q{k + 1}", "quickbird", f"{ms[k]:.4f}", f"{ml[k]:.4f}"])
    paths = {}
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(4326)
    for name, rows in (("gcps", range(12)), ("checkpoints", range(12, 18))):
        paths[name] = str(work / f"{name}.gpkg")
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(paths[name])
        layer = ds.CreateLayer(name, srs, ogr.wkbPoint25D)
        layer.CreateField(ogr.FieldDefn("point_id", ogr.OFTString))
        layer.CreateField(ogr.FieldDefn("height", ogr.OFTReal))
        for k in rows:
            f = ogr.Feature(layer.GetLayerDefn())
            f.SetField("point_id", f"Q{k + 1}")
            f.SetField("height", float(h[k]))
            g = ogr.Geometry(ogr.wkbPoint25D)
            g.AddPoint(float(loc.lon[k]), float(loc.lat[k]), float(h[k]))
            f.SetGeometry(g)
            layer.CreateFeature(f)
        ds = None
    return {"images": [image], "measurements": str(work / "measurements.csv"), "dem": dem_path,
            "extra": ["DEM_VERTICAL=0", "DEM_SIGMA=2", f"GCPS={paths['gcps']}",
                      f"CHECKPOINTS={paths['checkpoints']}"]}, ""


PREPARE = {"spot7": prepare_spot7, "ventoux": prepare_ventoux, "giza": prepare_giza,
           "s2p": prepare_s2p, "quickbird": prepare_quickbird}


def datum_shift(images, table):
    """The largest ground offset (metres) of the adjusted models at the
    images' centres at HEIGHT_OFF, from the image parameter table."""
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.accuracy import ground_shift
    with open(table, newline="") as f:
        rows = {r["image_id"]: [float(r[k]) for k in ("e0", "e1", "e2", "f0", "f1", "f2")]
                for r in csv.DictReader(f)}
    worst = 0.0
    for path in images:
        rpc = read_rpc(path)
        if rpc.image_id not in rows:
            continue
        s, l = rpc.pixel_grid(2)
        loc = rpc.localize(np.array([s.mean()]), np.array([l.mean()]),
                           np.array([rpc.height_off]))
        d = ground_shift(rpc, rows[rpc.image_id], loc.lon, loc.lat, [rpc.height_off])
        worst = max(worst, float(np.max(np.hypot(*d.T))))
    return worst


def run_set(profile, name, work, methods):
    """The table rows of one set."""
    work.mkdir(parents=True, exist_ok=True)
    data, failure = PREPARE[name](profile, work)
    if data is None:
        return [[name, "-", failure, "", "", "", "", ""]]
    rows = []
    for method in methods:
        out = work / f"m{method}"
        out.mkdir(exist_ok=True)
        rc, res, log, err, seconds = qgis_process(
            profile, "rpcblock:geoposition", *[f"IMAGES={p}" for p in data["images"]],
            f"MEASUREMENTS={data['measurements']}", f"DEM={data['dem']}", f"METHOD={method}",
            *data["extra"], f"OUTPUT_POINTS={out / 'p.gpkg'}",
            f"OUTPUT_IMAGES={out / 'i.csv'}")
        warnings = sum(len(v) for k, v in log.items() if "warn" in k.lower())
        if rc:
            rows.append([name, METHODS[method], f"{rc}: {err[0][:120]}", warnings, "", "", "",
                         f"{seconds:.0f}"])
            continue
        shift = datum_shift(data["images"], out / "i.csv")
        plane = res.get("RMS_PLANE")
        rows.append([name, METHODS[method], "0", warnings, f"{res['RMS_PX']:.3f}",
                     f"{shift:.2f}", f"{plane:.2f}" if plane is not None else "-",
                     f"{seconds:.0f}"])
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--methods", default="3,0,1,2",
                    help="METHOD indices: 0 planar, 1 planar + L1, 2 bundle, 3 adaptive")
    ap.add_argument("--work", help="folder for the runs (default: a temporary one)")
    ap.add_argument("--markdown", help="also write the table to this file")
    args = ap.parse_args(argv)
    sets = [s for s in args.sets.split(",") if s]
    unknown = sorted(set(sets) - set(SETS))
    if unknown:
        ap.error(f"unknown set(s) {', '.join(unknown)}; the sets: {', '.join(SETS)}")
    methods = [int(m) for m in args.methods.split(",")]
    from pathlib import Path

    from helpers import fresh_profile
    with tempfile.TemporaryDirectory(prefix="rpcblock-realdata-") as scratch:
        work = Path(args.work) if args.work else Path(scratch)
        work.mkdir(parents=True, exist_ok=True)
        profile = fresh_profile(work, ROOT) if not (work / "qgis-profile").exists() \
            else work / "qgis-profile"
        rows = []
        for name in sets:
            rows += run_set(profile, name, work / name, methods)
            print(f"{name}: done", file=sys.stderr)
    text = markdown(rows)
    print(text, end="")
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as f:
            f.write(text)
    return rows


def markdown(rows):
    """The table of ``rows`` in Markdown."""
    head = ["set", "method", "rc", "warnings", "RMS_PX", "datum shift (m)",
            "check RMS plane (m)", "time (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(v).replace("|", "/") for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
