"""Test helpers: the real RPC material in ../shared/data turned into rasters that
GDAL opens in each of its RPC formats, and small hand-made blocks."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.environ.get("RPCBLOCK_SHARED_DATA", os.path.join(os.path.dirname(ROOT), "shared", "data"))
GDAL_AT = os.path.join(SHARED, "gdal_autotest")
RPCM = os.path.join(SHARED, "rpcm")

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
QGIS_PROCESS = shutil.which("qgis_process.bin") or "/usr/bin/qgis_process.bin"


def shared(*parts):
    path = os.path.join(SHARED, *parts)
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"Shared test data {path} is missing; the tests read the real RPC files from "
            "../shared/data (or $RPCBLOCK_SHARED_DATA).")
    return path


def _tiny_tif(path, size=(10, 10)):
    from osgeo import gdal

    gdal.UseExceptions()
    gdal.GetDriverByName("GTiff").Create(path, size[0], size[1], 1)


def write_rpc_vrt(path, metadata, size):
    """An RPC-only VRT 'image' of the given size (width, height) carrying
    ``metadata``."""
    from rpcblock.core.simulate.output import write_rpc_only_vrt
    write_rpc_only_vrt(path, metadata, size[0], size[1])


def _build_catalogue(folder):
    """label -> path of a raster carrying the RPC, one per file and format."""
    cat = {}
    g = os.path.join(GDAL_AT, "gcore")
    for label, rel in (("qb_vrt", "gcore/rpc.vrt"), ("gdal5395_vrt", "gcore/rpc_5395.vrt"),
                       ("ikonos_tif_tags", "gcore/byte_rpc.tif"),
                       ("bug2460_tif_tags", "alg/test_rpc_with_gt_bug_2460.tif")):
        cat[label] = shared("gdal_autotest", rel)
    sidecars = {
        "wv3_rpb": ("md_dg.tif", [(os.path.join(g, "md_dg.RPB"), "md_dg.RPB"),
                                  (os.path.join(g, "md_dg.IMD"), "md_dg.IMD")]),
        "wv3_dgxml": ("md_dg_2.tif", [(os.path.join(g, "md_dg_2.XML"), "md_dg_2.XML")]),
        "ikonos_rpc_txt": ("md_ge_rgb_0010000.tif",
                           [(os.path.join(g, "md_ge_rgb_0010000_rpc.txt"), "md_ge_rgb_0010000_rpc.txt")]),
        "hobart_rpc_txt": ("test.tif", [(os.path.join(g, "test_rpc.txt"), "test_rpc.txt")]),
        "orbview_rpc_txt": ("md_ov.tif", [(os.path.join(g, "md_ov_rpc.txt"), "md_ov_rpc.txt"),
                                          (os.path.join(g, "md_ov.pvl"), "md_ov.pvl")]),
        "kompsat_rpc": ("md_kompsat.tif", [(os.path.join(g, "md_kompsat.rpc"), "md_kompsat.rpc"),
                                           (os.path.join(g, "md_kompsat.txt"), "md_kompsat.txt")]),
        "alos_rpc": ("IMG-md_alos.tif", [(os.path.join(g, "alos", "RPC-md_alos.txt"), "RPC-md_alos.txt"),
                                         (os.path.join(g, "alos", "summary.txt"), "summary.txt")]),
        "pleiades_dimap_v2": ("IMG_md_ple_R1C1.tif", [
            (os.path.join(GDAL_AT, "gdrivers", "DIM_md_ple.XML"), "DIM_md_ple.XML"),
            (os.path.join(GDAL_AT, "gdrivers", "RPC_md_ple.XML"), "RPC_md_ple.XML")]),
        "pneo_dimap_v3": ("IMG_md_pneo_R1C1.tif", [
            (os.path.join(GDAL_AT, "gdrivers", "DIM_md_pneo.XML"), "DIM_md_pneo.XML"),
            (os.path.join(GDAL_AT, "gdrivers", "RPC_md_pneo.XML"), "RPC_md_pneo.XML")]),
        "rpcm_ikonos": ("img.tif", [(os.path.join(RPCM, "rpc_IKONOS.txt"), "img_rpc.txt")]),
        "rpcm_planet_l1a": ("img.tif", [(os.path.join(RPCM, "rpc_PLANET_L1A.txt"), "img_rpc.txt")]),
        "rpcm_planet_l1b": ("img.tif", [(os.path.join(RPCM, "rpc_PLANET_L1B.txt"), "img_rpc.txt")]),
        "rpcm_wv1": ("img.tif", [(os.path.join(RPCM, "rpc_WV1.xml"), "img.XML")]),
        "rpcm_wv2": ("img.tif", [(os.path.join(RPCM, "rpc_WV2.xml"), "img.XML")]),
        "rpcm_wv3": ("img.tif", [(os.path.join(RPCM, "rpc_WV3.xml"), "img.XML")]),
        "rpcm_skysat": ("20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn.tif", [
            (os.path.join(RPCM, "20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn_RPC.TXT"),
             "20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn_RPC.TXT")]),
    }
    for label, (image, files) in sidecars.items():
        d = os.path.join(folder, label)
        os.makedirs(d, exist_ok=True)
        for src, name in files:
            if not os.path.exists(src):
                raise FileNotFoundError(f"Shared test data {src} is missing.")
            shutil.copy(src, os.path.join(d, name))
        _tiny_tif(os.path.join(d, image))
        cat[label] = os.path.join(d, image)
    oracle = json.load(open(shared("gdal_autotest", "gdal_rpc_oracle_cases.json")))
    for key, entry in oracle["rpc_definitions"].items():
        if not key.startswith(("transformer.py", "warp.py", "test_gdalwarp_lib.py")):
            continue
        label = "oracle_" + key.split("::")[1].replace("#0", "")
        md = entry["rpc"]
        size = tuple(max(1, int(abs(float(md[o].split()[0])) + abs(float(md[c].split()[0]))))
                     for o, c in (("SAMP_OFF", "SAMP_SCALE"), ("LINE_OFF", "LINE_SCALE")))
        path = os.path.join(folder, label + ".vrt")
        write_rpc_vrt(path, {k: v for k, v in md.items()}, size)
        cat[label] = path
    return cat


def make_small_block(folder):
    """A two-image block on a real RPC (QuickBird, rpc.vrt) with a smooth DEM:
    both images carry the same RPC, but the points measured in image b are 3
    pixels off in sample (an RPC bias). Returns paths and truth."""
    from osgeo import gdal
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    from rpcblock.core.geometry.rpcformats import read_rpc

    os.makedirs(folder, exist_ok=True)
    base = read_rpc(shared("gdal_autotest", "gcore", "rpc.vrt"))
    md = dict(gdal.Open(shared("gdal_autotest", "gcore", "rpc.vrt")).GetMetadata("RPC"))
    size = (2000, 2000)
    paths = {}
    for name in ("img_a", "img_b"):
        paths[name] = os.path.join(folder, name + ".vrt")
        write_rpc_vrt(paths[name], md, size)
    lon0, lat0 = base.lon_off - 0.5 * abs(base.lon_scale), base.lat_off - 0.5 * abs(base.lat_scale)
    n = 120
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = 120.0 + 40.0 * np.sin(2 * np.pi * X) * np.cos(2 * np.pi * Y)
    step = abs(base.lon_scale) / n
    dem_path = os.path.join(folder, "dem.tif")
    write_geotiff(dem_path, z, (lon0, step, 0, lat0 + abs(base.lat_scale), 0, -abs(base.lat_scale) / n))
    dem = Dem.open(dem_path)
    rng = np.random.default_rng(7)
    lon = lon0 + rng.uniform(0.2, 0.8, 25) * abs(base.lon_scale)
    lat = lat0 + rng.uniform(0.2, 0.8, 25) * abs(base.lat_scale)
    h = dem.sample(lon, lat)
    s, l = base.project(lon, lat, h)
    rows = []
    for k in range(lon.size):
        rows.append((f"P{k + 1}", "img_a", s[k], l[k]))
        rows.append((f"P{k + 1}", "img_b", s[k] + 3.0, l[k]))
    csv = os.path.join(folder, "measurements.csv")
    with open(csv, "w") as f:
        f.write("point_id,image_id,sample,line\n")
        for r in rows:
            f.write(f"{r[0]},{r[1]},{r[2]:.6f},{r[3]:.6f}\n")
    return {"images": [paths["img_a"], paths["img_b"]], "dem": dem_path, "measurements": csv,
            "lon": lon, "lat": lat, "h": h}


def true_pixels(block, problem):
    """The noise-free pixel (sample, line; RPC convention, the true camera) of
    every measurement of ``problem``, a problem built from ``block``'s
    measurements: shape (M, 2)."""
    m = block.measurements
    truth = {(p, i): (s, l) for p, i, s, l in zip(m.point_id.tolist(), m.image_id.tolist(),
                                                  block.true_sample.tolist(),
                                                  block.true_line.tolist())}
    return np.array([truth[(problem.point_ids[p], problem.image_ids[j])]
                     for p, j in zip(problem.obs_point.tolist(), problem.obs_image.tolist())])


def oracle_problem(block, scenario):
    """The scenario's problem with the true biases known: per image, the
    affine correction (the problem's bias model's terms, in its normalised
    image coordinates) that best maps the vendor RPC's projection of the true
    ground points to their true pixels, least squares over the image's
    measurements, is taken out of the measurements; their noise stays. The
    bias priors are made tight (1e-6 px) so that an adjustment keeps the
    biases at zero. Adjusting it gives the floor of the same estimator on the
    same DEM and noise: what perfect bias knowledge would reach."""
    from dataclasses import replace

    from rpcblock.core.data.block import Sigmas

    prob = scenario.problem
    true_px = true_pixels(block, prob)
    vendor = np.empty((prob.n_obs, 2))
    for j, rpc in enumerate(prob.rpcs):
        sel = prob.obs_image == j
        g = scenario.truth[prob.obs_point[sel]]
        vendor[sel] = np.stack(rpc.project(g[:, 0], g[:, 1], g[:, 2]), axis=1)
    d = true_px - vendor
    sn, ln = prob.normalised_image_coords(vendor[:, 0], vendor[:, 1])
    active = prob.bias_model.active
    sample, line = prob.sample.copy(), prob.line.copy()
    for j in range(prob.n_images):
        sel = prob.obs_image == j
        for axis, k0, out in ((0, 0, sample), (1, 3, line)):
            cols = [c for c in (0, 1, 2) if k0 + c in active]
            X = np.stack([np.ones(sel.sum()), sn[sel], ln[sel]], axis=1)[:, cols]
            coef, *_ = np.linalg.lstsq(X, d[sel, axis], rcond=None)
            out[sel] -= X @ coef
    s = prob.sigmas
    tight = Sigmas(image_tp=s.image_tp, image_gcp=s.image_gcp, gcp_plane=s.gcp_plane,
                   gcp_height=s.gcp_height, bias=1e-6, bias_linear=1e-6, dem=s.dem)
    return replace(prob, sample=sample, line=line, sigmas=tight)


def unadjusted_check_accuracy(folder, dem_name="srtm_like"):
    """The no-adjustment baseline of a block written by rpcblock:simulateblock
    in ``folder``: every check point ray-traced onto the DEM through the
    vendor RPCs of the images that measure it (positions averaged), against
    its surveyed coordinates. Returns core.accuracy.CheckAccuracy (UTM
    metres)."""
    import csv

    from osgeo import ogr
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.raytrace import trace_points
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.accuracy import differences

    images = os.path.join(folder, "images")
    models = {}
    for name in sorted(os.listdir(images)):
        models[os.path.splitext(name)[0]] = read_rpc(os.path.join(images, name))
    ds = ogr.Open(os.path.join(folder, "checkpoints.gpkg"))
    check = {}
    for f in ds.GetLayer(0):
        g = f.GetGeometryRef()
        check[f.GetField("point_id")] = (g.GetX(), g.GetY(), f.GetField("height"))
    rows = [r for r in csv.DictReader(open(os.path.join(folder, "measurements.csv")))
            if r["point_id"] in check]
    est = trace_points(models, [r["point_id"] for r in rows], [r["image_id"] for r in rows],
                       [float(r["sample"]) for r in rows], [float(r["line"]) for r in rows],
                       Dem.open(os.path.join(folder, "dems", dem_name + ".tif")))
    ref = np.array([check[p] for p in est.point_id.tolist()])
    return differences(est.point_id, est.lon, est.lat, est.h, ref[:, 0], ref[:, 1], ref[:, 2])


def qgis_process_env(profile, unset=()):
    """The environment of a qgis_process run on the QGIS profile root
    ``profile``, this interpreter's environment first on PATH, without the
    variables ``unset``."""
    env = {k: v for k, v in os.environ.items() if k not in unset}
    env["QT_QPA_PLATFORM"] = "offscreen"
    env["QGIS_CUSTOM_CONFIG_PATH"] = str(profile)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    return env


def fresh_profile(tmp_path, plugin_source, copy=False):
    """A new QGIS profile root under ``tmp_path`` with ``plugin_source``
    linked (or copied) as the rpcblock plugin, enabled."""
    profile = tmp_path / "qgis-profile"
    plugins = profile / "profiles" / "default" / "python" / "plugins"
    plugins.mkdir(parents=True)
    if copy:
        shutil.copytree(plugin_source, plugins / "rpcblock")
    else:
        os.symlink(plugin_source, plugins / "rpcblock")
    out = subprocess.run([QGIS_PROCESS, "plugins", "enable", "rpcblock"],
                         env=qgis_process_env(profile), capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return profile


def qgis_process_run(profile, *args, unset=(), timeout=600):
    """``qgis_process.bin --json ARGS`` on ``profile`` (see
    :func:`qgis_process_env`): the completed process; ``timeout`` in
    seconds (subprocess.TimeoutExpired beyond)."""
    return subprocess.run([QGIS_PROCESS, "--json", *args],
                          env=qgis_process_env(profile, unset), capture_output=True, text=True,
                          timeout=timeout)


def qgis_process_json(profile, *args):
    """The JSON of a qgis_process run that must succeed."""
    out = qgis_process_run(profile, *args)
    if out.returncode != 0:
        raise AssertionError(f"qgis_process failed ({out.returncode}): {out.stderr[-3000:]}")
    return json.loads(out.stdout)


def reference_block(folder, preset="th1", width=400, factors=(1.0,), cameras=("NAD",),
                    scenes=2, passes=1, scene_length=None):
    """A small rendered block (``passes`` passes 8 km apart of ``scenes``
    scenes of ``width`` pixels and ``scene_length`` metres, square pixels
    by default; the given cameras, the SRTM-like DEM) and reference
    orthoimages of its ground at ``factors`` times the finest image GSD, on
    another date (core.simulate.output.write_reference). Returns a dict:
    block, paths (write_block's), dem (core Dem), dem_path, references
    (factor -> path)."""
    from dataclasses import replace

    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.simulate.block import PassSpec, generate, subset, th1_like, zy3_like
    from rpcblock.core.simulate.output import write_block, write_reference
    spec = {"th1": th1_like, "zy3": zy3_like}[preset]()
    gsd = min(c.gsd for c in spec.cameras)
    spec = replace(spec, cameras=tuple(replace(c, width=width) for c in spec.cameras),
                   scene_length=scene_length or width * spec.cameras[1].gsd,
                   passes=((PassSpec("P1", 0.0),) if passes == 1 else
                           (PassSpec("P1", -4000.0), PassSpec("P2", 4000.0))),
                   dems=tuple(d for d in spec.dems if d.name == "srtm_like"), n_scenes=scenes)
    block = subset(generate(spec), cameras=list(cameras))
    paths = write_block(block, folder, render_pixels=True)
    z, gt, _ = block.dems["srtm_like"]
    refs = {f: write_reference(block, os.path.join(folder, f"reference_{f:g}x.tif"), f * gsd)
            for f in factors}
    return dict(block=block, paths=paths, dem=Dem(heights=z, geotransform=gt, crs_wkt=""),
                dem_path=paths["dems"]["srtm_like"], references=refs)


def reference_errors(gcps, pixel_truth):
    """Plane error (metres, east and north, shape (M, 2)) of every
    measurement of reference GCPs ``gcps`` (core ReferenceGcps): the true
    ground point of its pixel (the simulator's per-pixel truth files,
    image id -> path) minus the GCP's lon, lat."""
    from rpcblock.core.geometry.geodesy import metres_per_degree
    from rpcblock.core.simulate.render import PixelTruth
    at = {p: k for k, p in enumerate(gcps.point_id.tolist())}
    out = np.empty((gcps.sample.size, 2))
    truths = {}
    for j, (p, i) in enumerate(zip(gcps.meas_point_id.tolist(), gcps.meas_image_id.tolist())):
        if i not in truths:
            truths[i] = PixelTruth.read(pixel_truth[i])
        glon, glat = truths[i].ground(gcps.sample[j:j + 1], gcps.line[j:j + 1])
        mx, my = metres_per_degree(glat[0])
        out[j] = ((glon[0] - gcps.lon[at[p]]) * mx, (glat[0] - gcps.lat[at[p]]) * my)
    return out


def reference_vs_surveyed(block, gcps, n_reference=30, n_surveyed=8, seed=3):
    """Check-point accuracy (core CheckAccuracy pair) of the adaptive
    adjustment of ``block`` with ``n_surveyed`` of its surveyed GCPs (the
    paper's layout), and with ``n_reference`` reference GCPs (``gcps``, a
    core ReferenceGcps; a seeded draw, their own sigmas) and none of the
    surveyed ones (their measurements left out); the same check points,
    tie points and DEM in both."""
    from dataclasses import replace

    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.data.block import BiasModel, build_problem
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.scenario import make_scenario
    sc = make_scenario(block, n_surveyed, "srtm_like")
    base = replace(sc.problem, bias_model=BiasModel.AFFINE)
    settings = AdaptiveSettings(IterationSettings(precision=False))
    r = adaptive_adjustment(base, sc.dem, settings)
    assert r.converged
    surveyed = check_accuracy(base, r.state)
    gcp_ids = set(base.point_ids[base.role == 0].tolist())
    pick = np.random.default_rng(seed).choice(gcps.point_id.size,
                                              min(n_reference, gcps.point_id.size),
                                              replace=False)
    chosen = set(gcps.point_id[pick].tolist())
    m = block.measurements
    keep = ~np.isin(m.point_id, sorted(gcp_ids)) & np.isin(m.point_id, base.point_ids)
    ref = np.isin(gcps.meas_point_id, sorted(chosen))
    n = int(keep.sum() + ref.sum())
    meas = Measurements(point_id=np.r_[m.point_id[keep], gcps.meas_point_id[ref]],
                        image_id=np.r_[m.image_id[keep], gcps.meas_image_id[ref]],
                        sample=np.r_[m.sample[keep], gcps.sample[ref]],
                        line=np.r_[m.line[keep], gcps.line[ref]], row=np.arange(1, n + 1))
    at = {p: k for k, p in enumerate(gcps.point_id.tolist())}
    control = {p: (gcps.lon[at[p]], gcps.lat[at[p]], gcps.h[at[p]]) for p in chosen}
    own = {p: (gcps.sigma_plane[at[p]], gcps.sigma_height[at[p]]) for p in chosen}
    chk = {p: tuple(base.survey[k]) for k, p in enumerate(base.point_ids.tolist())
           if base.role[k] == 1}
    problem = build_problem(block.rpcs_of(meas.images), meas, control, chk,
                            BiasModel.AFFINE, base.sigmas, control_sigma=own,
                            reference=chosen)
    r = adaptive_adjustment(problem, sc.dem, settings)
    assert r.converged
    return surveyed, check_accuracy(problem, r.state)
