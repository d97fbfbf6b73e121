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


def recording_feedback():
    """A QgsProcessingFeedback that keeps what a run tells it, in order:
    ``infos`` (pushInfo), ``warnings`` (pushWarning), ``errors``
    (reportError) and ``messages`` (warnings and errors together). QGIS is
    imported on call, so that the core tests can import this module."""
    from qgis.core import QgsProcessingFeedback

    class Recording(QgsProcessingFeedback):
        def __init__(self):
            super().__init__()
            self.infos, self.warnings, self.errors, self.messages = [], [], [], []

        def pushInfo(self, info):  # noqa: N802 (QGIS API)
            self.infos.append(info)
            super().pushInfo(info)

        def pushWarning(self, text):  # noqa: N802 (QGIS API)
            self.warnings.append(text)
            self.messages.append(text)
            super().pushWarning(text)

        def reportError(self, text, fatal=False):  # noqa: N802 (QGIS API)
            self.errors.append(text)
            self.messages.append(text)
            super().reportError(text, fatal)
    return Recording()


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


def reference_vs_surveyed(block, gcps, n_reference=30, n_surveyed=8, seed=3, dem=None):
    """Check-point accuracy (core CheckAccuracy triple) of the adaptive
    adjustment of ``block`` with ``n_surveyed`` of its surveyed GCPs (the
    paper's layout), with ``n_reference`` reference GCPs (``gcps``, a
    core ReferenceGcps; a seeded draw, their own sigmas) and none of the
    surveyed ones (their measurements left out), and of the free network
    (no GCP); the same check points, tie points and DEM in all three.
    ``dem`` (core Dem) replaces the block's SRTM-like DEM, in the
    adjustments and as the reference GCPs' heights."""
    from dataclasses import replace

    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.data.block import BiasModel, build_problem
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.scenario import make_scenario
    sc = make_scenario(block, n_surveyed, "srtm_like")
    dem = sc.dem if dem is None else dem
    base = replace(sc.problem, bias_model=BiasModel.AFFINE)
    settings = AdaptiveSettings(IterationSettings(precision=False))
    r = adaptive_adjustment(base, dem, settings)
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
    h = dem.sample(gcps.lon, gcps.lat)
    control = {p: (gcps.lon[at[p]], gcps.lat[at[p]], h[at[p]]) for p in chosen}
    own = {p: (gcps.sigma_plane[at[p]], gcps.sigma_height[at[p]]) for p in chosen}
    chk = {p: tuple(base.survey[k]) for k, p in enumerate(base.point_ids.tolist())
           if base.role[k] == 1}
    problem = build_problem(block.rpcs_of(meas.images), meas, control, chk,
                            BiasModel.AFFINE, base.sigmas, control_sigma=own,
                            reference=chosen)
    r = adaptive_adjustment(problem, dem, settings)
    assert r.converged
    tie = ~np.isin(meas.point_id, sorted(chosen))
    ties = Measurements(point_id=meas.point_id[tie], image_id=meas.image_id[tie],
                        sample=meas.sample[tie], line=meas.line[tie], row=meas.row[tie])
    free = build_problem(block.rpcs_of(ties.images), ties, {}, chk, BiasModel.AFFINE,
                         base.sigmas)
    f = adaptive_adjustment(free, dem, settings)
    assert f.converged
    return surveyed, check_accuracy(problem, r.state), check_accuracy(free, f.state)


def preset_spec(preset, dems=("srtm_like", "aster_like"), **fields):
    """The spec of a simulator preset (``th1_like``, ``zy3_like``) with only
    the named reference DEMs (in the preset's order) and ``fields``
    replaced: by default without the 1/3-arc-second "fine" DEM, which only
    the orthoimage tests need and which is the slowest to sample."""
    from dataclasses import replace

    s = preset()
    return replace(s, dems=tuple(d for d in s.dems if d.name in dems), **fields)


# --- The simulator's blocks, generated once and shared ----------------------

#: Where the tests keep what they compute once for many runs: the simulated
#: blocks and the slow independent references ("off": nothing on disk).
TEST_CACHE = os.environ.get("RPCBLOCK_TEST_CACHE", os.path.join(ROOT, ".pytest_cache", "rpcblock"))


def code_digest(stages):
    """A digest of the source of the stages of core/ named in ``stages``
    (e.g. "geometry", "data"), of core's root modules (used by every stage)
    and of the versions of Python, numpy and scipy: what a value computed
    from those stages alone depends on (docs/layout.md's import rule says
    which stages a stage builds on)."""
    import hashlib

    import scipy

    core = os.path.join(ROOT, "core")
    digest = hashlib.sha256(f"{sys.version} numpy {np.__version__} scipy {scipy.__version__}"
                            .encode())
    files = [os.path.join(core, n) for n in os.listdir(core) if n.endswith(".py")]
    for stage in stages:
        folder = os.path.join(core, stage)
        files += [os.path.join(folder, n) for n in os.listdir(folder) if n.endswith(".py")]
    for path in sorted(files):
        digest.update(os.path.relpath(path, core).encode())
        with open(path, "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()[:16]


def _locked_file(kind, stages, name):
    """The path of the cache file ``name`` of ``kind`` under the digest of
    ``stages`` and an open lock file for it (None, None with the cache off).
    Files of other digests of ``kind`` are removed: they can never be read
    again."""
    import shutil

    if TEST_CACHE == "off":
        return None, None
    key = code_digest(stages)
    parent = os.path.join(TEST_CACHE, kind)
    os.makedirs(os.path.join(parent, key), exist_ok=True)
    for other in os.listdir(parent):
        if other != key:
            shutil.rmtree(os.path.join(parent, other), ignore_errors=True)
    path = os.path.join(parent, key, name)
    return path, open(path + ".lock", "w")


def _store(path, value):
    import pickle

    tmp = f"{path}.{os.getpid()}.part"
    with open(tmp, "wb") as f:
        pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def remembered(kind, stages, inputs, compute):
    """``compute()``, a value that depends on ``inputs`` (picklable) and on
    the code of ``stages`` alone, computed once and kept on disk
    (``TEST_CACHE``): for a slow independent reference that many runs ask
    for with the same inputs, e.g. a mutation run's every mutant of a module
    the reference does not use. A second process asking for it meanwhile
    waits for the first."""
    import fcntl
    import pickle

    name = fingerprint(inputs) + ".pickle"
    path, lock = _locked_file(kind, stages, name)
    if path is None:
        return compute()
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if os.path.exists(path):
            with open(path, "rb") as f:
                return pickle.load(f)
        value = compute()
        _store(path, value)
        return value


_ATOMS = (str, bytes, int, float, complex, type(None), np.generic)


def _walk(obj, visit, seen=None):
    """Call ``visit`` on ``obj`` and on everything reachable from it through
    dataclass fields, dicts, lists, tuples and instance attributes, each
    object once, in a fixed order."""
    import dataclasses

    seen = set() if seen is None else seen
    if isinstance(obj, _ATOMS):
        visit(obj)                  # shared or not alike: pickling does not keep it
        return
    if id(obj) in seen:
        return
    seen.add(id(obj))
    visit(obj)
    if isinstance(obj, np.ndarray):
        return
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        children = [getattr(obj, f.name) for f in dataclasses.fields(obj)]
    elif isinstance(obj, dict):
        children = [v for kv in obj.items() for v in kv]
    elif isinstance(obj, (list, tuple)):
        children = obj
    elif hasattr(obj, "__dict__") and not isinstance(obj, type):
        children = list(vars(obj).values())
    else:
        children = ()
    for child in children:
        _walk(child, visit, seen)


def _read_only(obj):
    """Make every numpy array reachable from ``obj`` read-only: a test that
    writes into a shared block fails at once instead of changing the block
    for the tests after it."""
    _walk(obj, lambda o: o.setflags(write=False) if isinstance(o, np.ndarray) else None)


def fingerprint(obj):
    """A digest of the values reachable from ``obj``: arrays by dtype, shape
    and contents (not by memory layout, which differs between a block just
    generated and one read back), everything else by type and ``repr``."""
    import hashlib

    digest = hashlib.sha256()

    def visit(o):
        if isinstance(o, np.ndarray):
            digest.update(f"{o.dtype.str}{o.shape}".encode())
            digest.update(np.ascontiguousarray(o).tobytes())
        elif isinstance(o, _ATOMS) or not hasattr(o, "__dict__") \
                and not isinstance(o, (dict, list, tuple)):
            digest.update(f"{type(o).__name__}:{o!r}".encode())
        else:
            digest.update(type(o).__qualname__.encode())
    _walk(obj, visit)
    return digest.hexdigest()[:24]


class SimulatedBlocks:
    """The simulator's blocks, each generated once and shared: the session
    fixture ``simulated`` (conftest.py) is one of these.

    ``simulated(spec, with_dems=True)`` returns what
    ``generate(spec, with_dems)`` returns. A block is generated once per
    spec without its DEMs (``spec.dems``) and each reference DEM is sampled
    once: ``generate`` draws every random number before the DEMs, and each
    DEM's noise from its own name's seed, so a DEM is the same whichever
    DEMs come with it. The blocks are kept on disk (``TEST_CACHE``, under
    the digest of the simulator's code and of the stages it builds on), so
    that the test processes of a run, and the runs after it until that code
    changes, share them; RPCBLOCK_TEST_CACHE=off keeps them in each
    process's memory only.

    The blocks handed out share their arrays, which are read-only: a test
    that changes a block (or a scenario made from it, whose DEM heights are
    the block's) works on its own copy (``copy.deepcopy``, or arrays
    copied before writing).
    """

    STAGES = ("simulate", "geometry", "data")

    def __init__(self):
        self._blocks = {}

    def __call__(self, spec, with_dems=True):
        from dataclasses import replace

        base_spec = replace(spec, dems=())
        want = {d.name for d in spec.dems} if with_dems else set()
        block = self._blocks.get(base_spec)
        if block is None or not want <= block.dems.keys():
            block = self._load_or_generate(base_spec, spec.dems if with_dems else (), block)
            _read_only(block)
            self._blocks[base_spec] = block
        dems = {d.name: block.dems[d.name] for d in spec.dems} if with_dems else {}
        return replace(block, spec=spec, dems=dems, images=list(block.images),
                       timings=dict(block.timings))

    def _load_or_generate(self, base_spec, dems, held):
        """The block of ``base_spec`` with at least the DEMs ``dems`` (and
        those of ``held``, the block this process has): from the disk, or
        generated with the DEMs missing there and stored."""
        import fcntl
        import hashlib
        import pickle
        from dataclasses import replace

        name = hashlib.sha256(repr(base_spec).encode()).hexdigest()[:24] + ".pickle"
        path, lock = _locked_file("blocks", self.STAGES, name)
        if path is None:
            return self._generate(base_spec, dems, held)
        # One lock per spec: a second process asking for the same block
        # waits for the first to write it, then reads it.
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            stored = None
            if os.path.exists(path):
                with open(path, "rb") as f:
                    stored = pickle.load(f)
                if stored.spec != base_spec:
                    stored = None               # a digest collision: make it anew
            if stored is not None and held is not None:
                stored = replace(stored, dems={**held.dems, **stored.dems})
            if stored is not None and {d.name for d in dems} <= stored.dems.keys():
                return stored
            block = self._generate(base_spec, dems, stored if stored is not None else held)
            _store(path, block)
            return block

    @staticmethod
    def _generate(base_spec, dems, held):
        """``held`` (or None) completed with the DEMs ``dems`` that it lacks,
        which are generated (with the block around them: the block itself
        comes out the same)."""
        from dataclasses import replace

        from rpcblock.core.simulate.block import generate

        missing = tuple(d for d in dems if held is None or d.name not in held.dems)
        if held is not None and not missing:
            return held
        block = generate(replace(base_spec, dems=missing), with_dems=bool(missing))
        if held is None:
            return replace(block, spec=base_spec)
        return replace(held, dems={**held.dems, **block.dems})


class Presets(dict):
    """The blocks of the simulator's two presets without the "fine" DEM
    (``preset_spec``'s default), by short name ("th1", "zy3"), each made
    when first asked for: the session fixture ``presets``."""

    def __init__(self, simulated):
        super().__init__()
        self._simulated = simulated

    def __missing__(self, name):
        from rpcblock.core.simulate.block import th1_like, zy3_like

        self[name] = self._simulated(preset_spec({"th1": th1_like, "zy3": zy3_like}[name]))
        return self[name]


def with_blunders(problem, fraction, seed, signed=False):
    """``problem`` with ``fraction`` of its tie-point measurements (at least
    one) moved by 20-100 pixels in a random direction, seeded: the new
    problem and the indices of the moved measurements. ``signed`` also
    draws a sign for each size (the same distribution, since the direction
    is uniform, but other draws: the blunders some tests were written
    with)."""
    from dataclasses import replace

    from rpcblock.core.data.block import Role

    rng = np.random.default_rng(seed)
    tp = np.nonzero(problem.role[problem.obs_point] == Role.TIE)[0]
    bad = rng.choice(tp, max(1, int(round(fraction * tp.size))), replace=False)
    size = rng.uniform(20, 100, bad.size)
    if signed:
        size = size * rng.choice([-1, 1], bad.size)
    angle = rng.uniform(0, 2 * np.pi, bad.size)
    dirty = replace(problem, sample=problem.sample.copy(), line=problem.line.copy())
    dirty.sample[bad] += size * np.cos(angle)
    dirty.line[bad] += size * np.sin(angle)
    return dirty, bad


def dense_step(r, w, A, B, obs_image, obs_point, I, P, Nee0, bee0, Npp0, bpp0, globals_=None):
    """The normal equations of ``core.adjust.normal.solve_step`` written out
    densely, one row per measurement coordinate (images, then points, then
    the globals ``(Npg, Ngg, bg)``): the solution and the matrix."""
    k, d = A.shape[2], B.shape[2]
    g = 0 if globals_ is None else globals_[1].shape[0]
    n = I * k + P * d + g
    N = np.zeros((n, n))
    b = np.zeros(n)
    for m in range(r.shape[0]):
        for row in range(2):
            j = np.zeros(n)
            j[obs_image[m] * k:(obs_image[m] + 1) * k] = A[m, row]
            j[I * k + obs_point[m] * d:I * k + (obs_point[m] + 1) * d] = B[m, row]
            N += w[m, row] * np.outer(j, j)
            b += w[m, row] * j * r[m, row]
    for i in range(I):
        N[i * k:(i + 1) * k, i * k:(i + 1) * k] += Nee0[i]
        b[i * k:(i + 1) * k] += bee0[i]
    for p in range(P):
        s = I * k + p * d
        N[s:s + d, s:s + d] += Npp0[p]
        b[s:s + d] += bpp0[p]
        if globals_ is not None:
            N[s:s + d, I * k + P * d:] += globals_[0][p]
            N[I * k + P * d:, s:s + d] += globals_[0][p].T
    if globals_ is not None:
        N[I * k + P * d:, I * k + P * d:] += globals_[1]
        b[I * k + P * d:] += globals_[2]
    return np.linalg.solve(N, b), N


def th1_srtm_block(simulated, cameras=("NAD",), **fields):
    """The TH-1-like preset with its SRTM-like DEM only (``fields`` replace
    the spec's: ``n_gcp``, ``n_tp``, ...), generated once per run
    (``simulated``), cut to the scenes of ``cameras``."""
    from rpcblock.core.simulate.block import subset, th1_like
    return subset(simulated(preset_spec(th1_like, ("srtm_like",), **fields)), cameras=cameras)


def point_models(problem, kind):
    """The kernel tests' parametrisations (``PointModel`` per point): every
    point on the DEM ("planar"), every point DEM-weighted
    ("dem_weighted"), or the bundle's mixed configuration (any other kind):
    every third tie or check point on the DEM, the others intersected."""
    from rpcblock.core.adjust.kernel import PointModel
    from rpcblock.core.data.block import Role
    if kind == "planar":
        return np.full(problem.n_points, PointModel.ON_DEM)
    if kind == "dem_weighted":
        return np.full(problem.n_points, PointModel.DEM_WEIGHTED)
    on = (problem.role != Role.CONTROL) & (np.arange(problem.n_points) % 3 == 0)
    return np.where(on, PointModel.ON_DEM, PointModel.FREE)


def mixed_block_case(simulated, n_gcp=8):
    """The kernel tests' block: the TH-1-like preset's forward and nadir
    scenes, 14 surveyed and 16 tie points, the SRTM-like DEM, ``n_gcp``
    GCPs: points of the stereo pair and points seen only by nadir scenes
    (weak), small enough for dense references. Returns the problem, the DEM
    and the ray-traced start state."""
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.simulate.scenario import make_scenario

    block = th1_srtm_block(simulated, ("NAD", "FWD"), n_gcp=14, n_tp=16)
    sc = make_scenario(block, n_gcp, "srtm_like")
    state, _ = initial_state(sc.problem, sc.dem)
    return sc.problem, sc.dem, state
