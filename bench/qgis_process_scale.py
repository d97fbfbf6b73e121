#!/usr/bin/env python3
"""The path users take on a large block: ``qgis_process.bin run
rpcblock:geoposition`` with the images given as a folder (IMAGE_LIST), against
the core-only time of the same job in this process.

The job: read the RPCs of every image and the measurement table written by
the simulator, admit them (intake), build the problem, adjust (METHOD, default
0 planar) and compute the check-point accuracy. The core-only run reads the
files with GDAL and numpy; the qgis_process run also starts QGIS, reads the
table and the point layers through QGIS, and writes the adjusted points, the
image parameters and the residuals (GeoPackage). Both must give the same
check-point RMS.

Usage:
  .venv/bin/python bench/qgis_process_scale.py --images 1000 --points 100000
  .venv/bin/python bench/qgis_process_scale.py --images 3 --points 333333
Ends with one JSON line: seconds of both, their ratio (the target is at most
1.3), the measurements, the peak resident memory of each (MB: this process's
for the core job, which includes simulating the block unless --keep names a
folder that holds one; qgis_process's own, read while it runs) and the stage
times read from the qgis_process log.
"""

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _surveyed(path):
    """{point_id: (lon, lat, h)} of a simulator point layer (GPKG, EPSG:4326)."""
    from osgeo import ogr
    ds = ogr.Open(path)
    out = {}
    for f in ds.GetLayer(0):
        g = f.GetGeometryRef()
        out[str(f.GetField("point_id"))] = (g.GetX(), g.GetY(), float(f.GetField("height")))
    return out


def core_job(folder, method):
    """The job without QGIS; returns (seconds, check-point RMS plane, RMS z,
    measurements, seconds per stage)."""
    from rpcblock.core.adjust.planar import PlanarSettings, planar_adjustment
    from rpcblock.core.data.block import BiasModel, Sigmas, build_problem
    from rpcblock.core.data.intake import admit
    from rpcblock.core.data.measurements import Measurements, read_csv_columns
    from rpcblock.core.geometry.dem import Dem, VerticalReference
    from rpcblock.core.geometry.rpcformats import image_list, read_rpc
    from rpcblock.core.products.accuracy import check_accuracy

    t0 = time.perf_counter()
    stages = {}
    t = [t0]

    def lap(name):
        now = time.perf_counter()
        stages[name] = round(now - t[0], 2)
        t[0] = now
    paths, _ = image_list(os.path.join(folder, "images"))
    models = {m.image_id: m for m in (read_rpc(p) for p in paths)}
    lap("reading the images")
    # The plugin's reader of a CSV path.
    pid, iid, smp, lin = read_csv_columns(
        os.path.join(folder, "measurements.csv"),
        lambda header: [header.index(n) for n in ("point_id", "image_id", "sample", "line")])
    meas = Measurements.from_rows(pid, iid, smp, lin, allow_duplicates=True)
    lap("reading the measurements")
    control = _surveyed(os.path.join(folder, "gcps.gpkg"))
    check = _surveyed(os.path.join(folder, "checkpoints.gpkg"))
    intake = admit(models, meas, control, check, False)
    lap("intake")
    dem = Dem.open(os.path.join(folder, "dems", "srtm_like.tif"), VerticalReference.ELLIPSOID)
    # DEM_SIGMA=5 in the qgis_process run: the DEM heights' sigma (metres).
    problem = build_problem(intake.models, intake.meas, intake.control, intake.check,
                            BiasModel.AFFINE, Sigmas(dem=5.0), allow_outside=True)
    lap("reading the DEM, building the problem")
    if method == 0:
        result = planar_adjustment(problem, dem, PlanarSettings())
    else:
        from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
        result = adaptive_adjustment(problem, dem, AdaptiveSettings())
    lap("ray tracing and adjustment")
    acc = check_accuracy(problem, result.state)
    lap("accuracy")
    return time.perf_counter() - t0, acc.rms_plane, acc.rms_z, problem.n_obs, stages


def _high_water_kb(pid):
    """VmHWM of a running process (kB), 0 once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def qgis_job(folder, method, out):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    cmd = ["/usr/bin/qgis_process.bin", "--json", "run", "rpcblock:geoposition", "--",
           f"IMAGE_LIST={os.path.join(folder, 'images')}",
           f"MEASUREMENTS={os.path.join(folder, 'measurements.csv')}",
           f"GCPS={os.path.join(folder, 'gcps.gpkg')}",
           f"CHECKPOINTS={os.path.join(folder, 'checkpoints.gpkg')}",
           f"DEM={os.path.join(folder, 'dems', 'srtm_like.tif')}", "DEM_VERTICAL=0",
           "DEM_SIGMA=5", f"METHOD={method}",
           f"OUTPUT_POINTS={os.path.join(out, 'points.gpkg')}",
           f"OUTPUT_IMAGES={os.path.join(out, 'images.gpkg')}",
           f"OUTPUT_RESIDUALS={os.path.join(out, 'residuals.gpkg')}"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # The child's own high-water mark, read while it runs: RUSAGE_CHILDREN
    # would report this process's peak, which a forked child inherits.
    peak_kb = [0]

    def watch():
        while proc.poll() is None:
            peak_kb[0] = max(peak_kb[0], _high_water_kb(proc.pid))
            time.sleep(0.05)
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    stdout, stderr = proc.communicate()
    seconds = time.perf_counter() - t0
    watcher.join()
    if proc.returncode != 0:
        sys.exit(f"qgis_process failed ({proc.returncode}):\n{stdout[-3000:]}\n"
                 f"{stderr[-3000:]}")
    doc = json.loads(stdout[stdout.index("{"):])
    stages = {}
    for line in doc.get("log", {}).get("info", []):
        if line.startswith("Timing: "):
            for part in line[len("Timing: "):].split(", "):
                m = re.match(r"(.*) ([0-9.]+) s$", part)
                if m:
                    stages[m.group(1)] = float(m.group(2))
    return seconds, doc["results"], stages, peak_kb[0] / 1024.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--method", type=int, default=0, choices=(0, 3),
                    help="0 planar (default), 3 adaptive")
    ap.add_argument("--keep", help="write the block into this folder and keep it")
    args = ap.parse_args(argv)
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.output import write_block

    folder = args.keep or tempfile.mkdtemp(prefix="rpcblock-qp-")
    t0 = time.perf_counter()
    if not os.path.exists(os.path.join(folder, "measurements.csv")):
        write_block(generate(large_block(args.images, args.points)), folder)
    t_sim = time.perf_counter() - t0
    t_core, rms_plane, rms_z, n_obs, core_stages = core_job(folder, args.method)
    out = tempfile.mkdtemp(prefix="rpcblock-qp-out-")
    try:
        t_qgis, results, stages, qgis_peak_mb = qgis_job(folder, args.method, out)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    n_images = len(os.listdir(os.path.join(folder, "images")))
    print(f"{n_images} images, {n_obs} measurements: core {t_core:.1f} s, qgis_process "
          f"{t_qgis:.1f} s (ratio {t_qgis / t_core:.2f}); check points plane {rms_plane:.3f} / "
          f"{results['RMS_PLANE']:.3f} m")
    print(json.dumps({"images": n_images, "measurements": int(n_obs), "method": args.method,
                      "simulate_s": round(t_sim, 1), "core_s": round(t_core, 2),
                      "qgis_process_s": round(t_qgis, 2), "ratio": round(t_qgis / t_core, 3),
                      "rms_plane_core_m": round(rms_plane, 4),
                      "rms_plane_qgis_m": round(results["RMS_PLANE"], 4),
                      "rms_z_core_m": round(rms_z, 4), "rms_z_qgis_m": round(results["RMS_Z"], 4),
                      "core_peak_mb": round(resource.getrusage(
                          resource.RUSAGE_SELF).ru_maxrss / 1024.0),
                      "qgis_process_peak_mb": round(qgis_peak_mb),
                      "core_stages_s": core_stages, "qgis_stages_s": stages}))


if __name__ == "__main__":
    main()
