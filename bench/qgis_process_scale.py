#!/usr/bin/env python3
"""The path users take on a large block: ``qgis_process.bin run
rpcblock:geoposition`` with the images given as a folder (IMAGE_LIST), against
the core-only time of the same job in this process and against
``scipy.optimize.least_squares`` on the same problem.

The job: read the RPCs of every image and the measurement table written by
the simulator, admit them (intake), build the problem, adjust (METHOD, default
0 planar; BIAS_MODEL affine as the core job, or the default Auto with
--bias-auto) and compute the check-point accuracy. The core-only run reads the
files with GDAL and numpy; the qgis_process run also starts QGIS, reads the
table and the point layers through QGIS, and writes the adjusted points, the
image parameters and the residuals (GeoPackage). Both must give the same
check-point RMS.

Three times of the qgis_process run: the whole process, the algorithm's own
(the ``algorithm`` entry of its "Timing:" log line, from the start of its work
to the end of its writing) and QGIS's start (``qgis_process.bin help`` of the
algorithm: the process without the run). The scipy baseline is
adjustment_scaling.planar_baseline (trf, sparse Jacobian, the same residuals,
priors and Huber loss) from the same ray-traced start, stopped after
--scipy-limit seconds (then its time is a lower bound, said in the JSON);
--scipy-limit 0 skips it.

Usage:
  .venv/bin/python bench/qgis_process_scale.py --images 40 --points 4900
  .venv/bin/python bench/qgis_process_scale.py --images 1000 --points 100000 --scipy-limit 300
  .venv/bin/python bench/qgis_process_scale.py --images 3 --points 333333 --scipy-limit 0
Ends with one JSON line: seconds of each, their ratios (the target of the
qgis_process run over the core job is at most 1.3), the measurements, the peak
resident memory of each (MB: this process's for the core job, which includes
simulating the block unless --keep names a folder that holds one;
qgis_process's own, read while it runs) and the stage times read from the
qgis_process log.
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
    return (time.perf_counter() - t0, acc.rms_plane, acc.rms_z, problem.n_obs, stages,
            (problem, dem, result))


def scipy_job(problem, dem, planar, time_limit_s):
    """scipy.optimize.least_squares on the planar problem from the ray-traced
    start: (seconds, finished, evaluations, largest distance to the planar
    solution in metres)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from adjustment_scaling import planar_baseline
    from rpcblock.core.adjust.start import initial_state

    state0, _ = initial_state(problem, dem)
    t0 = time.perf_counter()
    state, nfev, finished, _ = planar_baseline(problem, dem, state0, time_limit_s=time_limit_s)
    seconds = time.perf_counter() - t0
    d = np.hypot((state.lon - planar.state.lon) * 85_000, (state.lat - planar.state.lat) * 111_000)
    return seconds, bool(finished), int(nfev), float(d.max())


def qgis_start_seconds():
    """Seconds of ``qgis_process.bin help rpcblock:geoposition``: QGIS's start
    with the plugin loaded, without a run."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    t0 = time.perf_counter()
    subprocess.run(["/usr/bin/qgis_process.bin", "help", "rpcblock:geoposition"], env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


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


def qgis_job(folder, method, out, bias_auto=False):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    cmd = ["/usr/bin/qgis_process.bin", "--json", "run", "rpcblock:geoposition", "--",
           f"IMAGE_LIST={os.path.join(folder, 'images')}",
           f"MEASUREMENTS={os.path.join(folder, 'measurements.csv')}",
           f"GCPS={os.path.join(folder, 'gcps.gpkg')}",
           f"CHECKPOINTS={os.path.join(folder, 'checkpoints.gpkg')}",
           f"DEM={os.path.join(folder, 'dems', 'srtm_like.tif')}", "DEM_VERTICAL=0",
           "DEM_SIGMA=5", f"METHOD={method}", f"BIAS_MODEL={3 if bias_auto else 2}",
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
    ap.add_argument("--bias-auto", action="store_true",
                    help="BIAS_MODEL Auto (the default of the algorithm) instead of affine")
    ap.add_argument("--scipy-limit", type=float, default=600.0,
                    help="seconds after which the scipy baseline stops (0: not run)")
    args = ap.parse_args(argv)
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.output import write_block

    folder = args.keep or tempfile.mkdtemp(prefix="rpcblock-qp-")
    t0 = time.perf_counter()
    if not os.path.exists(os.path.join(folder, "measurements.csv")):
        write_block(generate(large_block(args.images, args.points)), folder)
    t_sim = time.perf_counter() - t0
    t_core, rms_plane, rms_z, n_obs, core_stages, solved = core_job(folder, args.method)
    out = tempfile.mkdtemp(prefix="rpcblock-qp-out-")
    try:
        t_qgis, results, stages, qgis_peak_mb = qgis_job(folder, args.method, out,
                                                         args.bias_auto)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    t_start = qgis_start_seconds()
    t_alg = stages.get("algorithm")
    n_images = len(os.listdir(os.path.join(folder, "images")))
    scipy = None
    if args.scipy_limit > 0 and args.method == 0:
        s_sec, s_done, s_nfev, s_dist = scipy_job(*solved, args.scipy_limit)
        scipy = {"seconds": round(s_sec, 2), "finished": s_done, "time_limit_s": args.scipy_limit,
                 "seconds_is_lower_bound": not s_done, "nfev": s_nfev,
                 "max_point_difference_m": round(s_dist, 4),
                 "over_algorithm": round(s_sec / t_alg, 1) if t_alg else None,
                 "over_qgis_process": round(s_sec / t_qgis, 1)}
    print(f"{n_images} images, {n_obs} measurements: core {t_core:.1f} s, qgis_process "
          f"{t_qgis:.1f} s (ratio {t_qgis / t_core:.2f}; the algorithm's own "
          f"{t_alg if t_alg is not None else float('nan'):.2f} s, QGIS's start "
          f"{t_start:.2f} s); check points plane {rms_plane:.3f} / "
          f"{results['RMS_PLANE']:.3f} m")
    if scipy:
        print(f"scipy least_squares: {scipy['seconds']:.1f} s"
              f"{' (stopped: a lower bound)' if not scipy['finished'] else ''}, "
              f"{scipy['over_algorithm']} x the algorithm's own time, "
              f"{scipy['over_qgis_process']} x the whole qgis_process run")
    print(json.dumps({"benchmark": "qgis_process_scale", "images": n_images,
                      "measurements": int(n_obs), "method": args.method,
                      "bias_model": "auto" if args.bias_auto else "affine",
                      "simulate_s": round(t_sim, 1), "core_s": round(t_core, 2),
                      "qgis_process_s": round(t_qgis, 2), "ratio": round(t_qgis / t_core, 3),
                      "algorithm_s": t_alg, "qgis_start_s": round(t_start, 2),
                      "scipy_least_squares": scipy,
                      "rms_plane_core_m": round(rms_plane, 4),
                      "rms_plane_qgis_m": round(results["RMS_PLANE"], 4),
                      "rms_z_core_m": round(rms_z, 4), "rms_z_qgis_m": round(results["RMS_Z"], 4),
                      "core_peak_mb": round(resource.getrusage(
                          resource.RUSAGE_SELF).ru_maxrss / 1024.0),
                      "qgis_process_peak_mb": round(qgis_peak_mb),
                      "core_stages_s": core_stages, "qgis_stages_s": stages}))


if __name__ == "__main__":
    main()
