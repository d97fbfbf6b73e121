"""Real RPCs as delivered, with simulated GCPs (issue 29): a check point that
cannot be located is not scored; the DEM's plausibility is judged where the
block is; heights in feet or above a geoid stop the run with the option to
set, and with it set the run is the clean one; a block in two parts is
named."""

import os

import numpy as np
import pytest
from helpers import recording_feedback, shared

#: The GCPs' and check points' measurement noise (pixels) and the image's
#: bias (pixels, sample and line) of the simulated QuickBird-2 block.
NOISE_PX = 0.2
BIAS_PX = (3.0, -2.0)


def _surveyed_layer(path, rows, epsg=4326):
    """A PointZ GeoPackage (EPSG:4326, or the compound ``epsg`` of WGS 84 and
    a geoid) of rows (point_id, lon, lat, h)."""
    from osgeo import ogr, osr
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(path)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    lyr = ds.CreateLayer("p", srs, ogr.wkbPoint25D)
    lyr.CreateField(ogr.FieldDefn("point_id", ogr.OFTString))
    for pid, lon, lat, h in rows:
        f = ogr.Feature(lyr.GetLayerDefn())
        f.SetField("point_id", pid)
        g = ogr.Geometry(ogr.wkbPoint25D)
        g.AddPoint(lon, lat, h)
        f.SetGeometry(g)
        lyr.CreateFeature(f)
    ds = None
    return path


@pytest.fixture(scope="module")
def quickbird(tmp_path_factory):
    """One QuickBird-2 image (the RPC of GDAL's rpc.vrt, Pyongyang; a
    2,000 x 2,000 RPC-only raster), a smooth DEM over its footprint whose
    north-east corner is nodata (beyond the DEM's cover), 8 GCPs and 6
    check points on the DEM, and the check point C_OFF in the corner
    without DEM heights. Measurements: the true pixels plus the image's bias
    and seeded noise."""
    from osgeo import gdal
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    from rpcblock.core.geometry.rpcformats import read_rpc
    from helpers import write_rpc_vrt
    folder = tmp_path_factory.mktemp("quickbird")
    md = dict(gdal.Open(shared("gdal_autotest", "gcore", "rpc.vrt")).GetMetadata("RPC"))
    image = str(folder / "qb02.vrt")
    write_rpc_vrt(image, md, (2000, 2000))
    rpc = read_rpc(image)
    corners = rpc.localize([0, 1999, 1999, 0], [0, 0, 1999, 1999], 100.0)
    lo0, lo1 = corners.lon.min() - 0.002, corners.lon.max() + 0.002
    la0, la1 = corners.lat.min() - 0.002, corners.lat.max() + 0.002
    n = 100
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = 100.0 + 30.0 * np.sin(2 * np.pi * X) * np.cos(np.pi * Y)
    gt = (lo0, (lo1 - lo0) / n, 0.0, la1, 0.0, -(la1 - la0) / n)
    holed = z.copy()
    holed[:25, 75:] = np.nan                         # north-east corner: no cover
    dem_path = str(folder / "dem.tif")
    write_geotiff(dem_path, holed, gt)
    full_path = str(folder / "dem_full.tif")
    write_geotiff(full_path, z, gt)
    dem = Dem.open(dem_path)
    rng = np.random.default_rng(29)
    s = rng.uniform(150, 1850, 14)
    l = rng.uniform(150, 1850, 14)
    # C_OFF: the pixel whose ground position is in the middle of the corner.
    off_lon, off_lat = lo0 + 0.875 * (lo1 - lo0), la1 - 0.125 * (la1 - la0)
    full = Dem.open(full_path)
    h_off = float(full.sample(off_lon, off_lat))
    so, lo_ = rpc.project(off_lon, off_lat, h_off)
    from rpcblock.core.geometry.raytrace import trace
    t = trace(rpc, s, l, dem)
    assert t.ok.all()
    ids = [f"G{k + 1}" for k in range(8)] + [f"C{k + 1}" for k in range(6)]
    truth = {p: (t.lon[k], t.lat[k], t.h[k]) for k, p in enumerate(ids)}
    truth["C_OFF"] = (off_lon, off_lat, h_off)
    px = dict(zip(ids, zip(s, l)))
    px["C_OFF"] = (float(so), float(lo_))
    csv = str(folder / "measurements.csv")
    with open(csv, "w") as f:
        f.write("point_id,image_id,sample,line\n")
        for p, (sk, lk) in px.items():
            ds_, dl_ = rng.normal(0.0, NOISE_PX, 2)
            f.write(f"{p},qb02,{sk + BIAS_PX[0] + ds_:.6f},{lk + BIAS_PX[1] + dl_:.6f}\n")
    gcps = _surveyed_layer(str(folder / "gcps.gpkg"),
                           [(p,) + truth[p] for p in ids if p.startswith("G")])
    checks = _surveyed_layer(str(folder / "checks.gpkg"),
                             [(p,) + truth[p] for p in list(ids[8:]) + ["C_OFF"]])
    checks_in = _surveyed_layer(str(folder / "checks_in.gpkg"),
                                [(p,) + truth[p] for p in ids[8:]])
    return {"image": image, "dem": dem_path, "dem_full": full_path, "measurements": csv,
            "gcps": gcps, "checks": checks, "checks_in": checks_in, "geotransform": gt,
            "heights": z, "folder": str(folder)}


def _run(qb, out, feedback=None, **extra):
    import processing
    os.makedirs(out, exist_ok=True)
    params = {"IMAGES": [qb["image"]], "MEASUREMENTS": qb["measurements"], "GCPS": qb["gcps"],
              "CHECKPOINTS": qb["checks"], "DEM": qb["dem"], "DEM_VERTICAL": 0,
              "DEM_SIGMA": 2.0, "OUTPUT_POINTS": os.path.join(out, "points.gpkg"),
              "OUTPUT_REPORT": os.path.join(out, "report.html")}
    params.update(extra)
    return processing.run("rpcblock:geoposition", params, feedback=feedback)


@pytest.mark.parametrize("method", [0, 3])
def test_a_check_point_that_cannot_be_located_is_not_scored(provider, quickbird, tmp_path,
                                                            method):
    """The issue's QuickBird-2 case: a check point seen in one image where
    the DEM has no height is "not located" in the points, the log and the
    report, and the check RMS and N_CHECK are those of the run without it
    (the baseline); before, it was scored at the DEM's fallback height."""
    from qgis.core import QgsVectorLayer
    log = recording_feedback()
    r = _run(quickbird, str(tmp_path / "with"), log, METHOD=method)
    base = _run(quickbird, str(tmp_path / "without"), METHOD=method,
                CHECKPOINTS=quickbird["checks_in"])
    assert base["N_CHECK"] == 6 and r["N_CHECK"] == 6
    for k in ("RMS_X", "RMS_Y", "RMS_PLANE", "RMS_Z", "MAX_PLANE", "MAX_Z"):
        # The point has no redundancy (one image, no DEM height): the
        # adjustment is the baseline's but for roundings.
        assert r[k] == pytest.approx(base[k], rel=1e-6, abs=1e-6), k
    assert base["RMS_PLANE"] < 2.0 and base["RMS_Z"] < 3.0
    status = {f["point_id"]: f["status"]
              for f in QgsVectorLayer(r["OUTPUT_POINTS"]).getFeatures()}
    assert status["C_OFF"] == "not located"
    assert all(status[f"C{k}"] != "not located" for k in range(1, 7))
    lost = [w for w in log.warnings if "cannot be located" in w]
    assert len(lost) == 1 and "1 check point(s)" in lost[0] and "C_OFF" in lost[0]
    report = open(r["OUTPUT_REPORT"]).read()
    accuracy = report[report.index("<h2>Check-point"):]
    assert "C_OFF" in accuracy and "not located" in accuracy


def _with_corner(qb, path, value, corner):
    """The fixture's full DEM grown by 60 cells west and south, with a
    20 x 20 block of cells (400) at ``value`` metres in ``corner`` of it:
    "far" (south-west, seen by no image) or "under" (the image's centre)."""
    from rpcblock.core.geometry.dem import write_geotiff
    z = qb["heights"]
    gt = qb["geotransform"]
    grown = np.pad(z, ((0, 60), (60, 0)), mode="edge")
    if corner == "far":
        grown[-20:, :20] = value
    else:
        r, c = grown.shape[0] // 2 - 40, grown.shape[1] // 2 + 30
        grown[r:r + 20, c:c + 20] = value
    write_geotiff(path, grown, (gt[0] - 60 * gt[1], gt[1], 0.0, gt[3], 0.0, gt[5]))
    return path


def test_implausible_heights_no_image_sees_are_a_note(provider, quickbird, tmp_path):
    """A DEM whose south-west corner, seen by no image, holds 400 cells of
    sea floor at -3,000 m runs, says so in the log, and gives the result
    of the same DEM with terrain heights there (the baseline); the same
    cells under the image are an error that counts them."""
    from qgis.core import QgsProcessingException
    far = _with_corner(quickbird, str(tmp_path / "sea.tif"), -3000.0, "far")
    land = _with_corner(quickbird, str(tmp_path / "land.tif"), 100.0, "far")
    under = _with_corner(quickbird, str(tmp_path / "under.tif"), -3000.0, "under")

    log = recording_feedback()
    r = _run(quickbird, str(tmp_path / "sea"), log, DEM=far, CHECKPOINTS=quickbird["checks_in"])
    base = _run(quickbird, str(tmp_path / "land"), DEM=land,
                CHECKPOINTS=quickbird["checks_in"])
    for k in ("RMS_X", "RMS_Y", "RMS_Z", "RMS_PX", "SIGMA0", "N_CHECK", "ITERATIONS"):
        assert r[k] == pytest.approx(base[k], rel=1e-9, abs=1e-9), k
    assert any("400 cells hold heights from -3000" in m and "no image sees them" in m
               for m in log.infos)
    assert not any("-3000" in w for w in log.warnings)
    os.makedirs(tmp_path / "under")
    with pytest.raises(QgsProcessingException, match="400 cells under the images' footprints "
                                                      "hold heights from -3000"):
        _run(quickbird, str(tmp_path / "under"), DEM=under)
    assert not os.listdir(tmp_path / "under")


def _read_points(path):
    """(point_id, lon, lat, h) of a PointZ layer."""
    from osgeo import ogr
    ds = ogr.Open(path)
    lyr = ds.GetLayer(0)
    out = [(f.GetField("point_id"),) + tuple(f.GetGeometryRef().GetPoint()) for f in lyr]
    ds = None
    return out


def test_a_block_in_two_parts_names_the_part_without_gcps(provider, tmp_path):
    """The simulated TH-1-like nadir block cut between its northern and
    southern scenes (a point seen on both sides keeps the side where it has
    more measurements), the GCPs of the south left out: the log warns that
    the block falls into 2 parts and that part 2 (the southern images) has no
    GCP, and gives the check RMS per part, whose counts add up to N_CHECK."""
    import csv

    import processing
    folder = str(tmp_path / "block")
    processing.run("rpcblock:simulateblock", {"PRESET": 0, "CAMERAS": [1], "DEMS": [1],
                                              "OUTPUT_FOLDER": folder})
    rows = list(csv.DictReader(open(os.path.join(folder, "measurements.csv"))))
    sides = {}
    for r in rows:
        sides.setdefault(r["point_id"], []).append("_S01_" in r["image_id"])
    north = {p: sum(v) >= len(v) - sum(v) for p, v in sides.items()}
    cut = str(tmp_path / "cut.csv")
    with open(cut, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(r for r in rows if ("_S01_" in r["image_id"]) == north[r["point_id"]])
    gcps = _surveyed_layer(str(tmp_path / "gcps.gpkg"), [
        g for g in _read_points(os.path.join(folder, "gcps.gpkg")) if north.get(g[0])])
    images = sorted(os.path.join(folder, "images", n)
                    for n in os.listdir(os.path.join(folder, "images")))
    log = recording_feedback()

    class Info(type(log)):
        infos = []

        def pushInfo(self, text):  # noqa: N802 (QGIS API)
            self.infos.append(text)
    log = Info()
    r = processing.run("rpcblock:geoposition", {
        "IMAGES": images, "MEASUREMENTS": cut, "GCPS": gcps, "GCP_HEIGHT_FIELD": "",
        "CHECKPOINTS": os.path.join(folder, "checkpoints.gpkg"),
        "DEM": os.path.join(folder, "dems", "srtm_like.tif"), "METHOD": 0,
        "OUTPUT_POINTS": str(tmp_path / "points.gpkg")}, feedback=log)
    assert any("falls into 2 parts" in w for w in log.warnings)
    assert any("part 2 (images P1_S02_NAD, P2_S02_NAD) has no GCP" in w for w in log.warnings)
    per_part = [m for m in log.infos if m.startswith("Check points of the block's part")]
    assert len(per_part) == 2 and "(no GCP in this part)" in per_part[1]
    counts = [int(m.split(": ")[1].split(",")[0]) for m in per_part]
    assert sum(counts) == r["N_CHECK"] and min(counts) > 0


def _scaled_layer(path, source, change, epsg=4326):
    """The PointZ layer ``source`` with ``change(lon, lat, h)`` as heights."""
    return _surveyed_layer(path, [(p, x, y, change(x, y, z))
                                  for p, x, y, z in _read_points(source)], epsg)


def _survey_with(qb, folder, change, epsg=4326):
    """GCPS and CHECKPOINTS (the check points on the DEM) with
    ``change(lon, lat, h)`` as heights: one survey, one unit and datum."""
    os.makedirs(folder)
    return {"GCPS": _scaled_layer(os.path.join(folder, "g.gpkg"), qb["gcps"], change, epsg),
            "CHECKPOINTS": _scaled_layer(os.path.join(folder, "c.gpkg"), qb["checks_in"],
                                         change, epsg)}


def _dem_with(qb, path, change):
    """The fixture's holed DEM with ``change(lon, lat, h)`` as heights
    (cell centres)."""
    from rpcblock.core.geometry.dem import write_geotiff
    from osgeo import gdal
    ds = gdal.Open(qb["dem"])
    z = ds.GetRasterBand(1).ReadAsArray().astype(float)
    nodata = ds.GetRasterBand(1).GetNoDataValue()
    z[z == nodata] = np.nan
    gt = qb["geotransform"]
    rows, cols = z.shape
    X, Y = np.meshgrid(gt[0] + (np.arange(cols) + 0.5) * gt[1],
                       gt[3] + (np.arange(rows) + 0.5) * gt[5])
    write_geotiff(path, change(X, Y, z), gt)
    return path


@pytest.fixture(scope="module")
def clean_run(provider, quickbird, tmp_path_factory):
    """The QuickBird-2 block's run with the check points on the DEM: the
    baseline of the unit and datum cases."""
    return _run(quickbird, str(tmp_path_factory.mktemp("clean")),
                CHECKPOINTS=quickbird["checks_in"])


def _egm96(lon, lat):
    from rpcblock.core.geometry.dem import VerticalReference, geoid_undulation
    return geoid_undulation(lon, lat, VerticalReference.EGM96)


@pytest.mark.parametrize("case,words,fix", [
    ("gcp_feet", "GCP_HEIGHT_UNIT", {"GCP_HEIGHT_UNIT": 1}),
    ("dem_feet", "DEM_HEIGHT_UNIT", {"DEM_HEIGHT_UNIT": 1}),
    ("gcp_geoid", "Set GCP_VERTICAL", {"GCP_VERTICAL": 1}),
    ("dem_geoid", "Set DEM_VERTICAL", {"DEM_VERTICAL": 1})])
def test_heights_in_feet_or_above_the_geoid_stop_with_the_option_to_set(
        provider, quickbird, clean_run, tmp_path, case, words, fix):
    """Pyongyang, EGM96 undulation about +19 m: GCP heights or DEM heights
    in feet, GCP heights above the geoid with an ellipsoidal DEM, a geoid DEM
    with ellipsoidal GCPs: each stops with an error that names the option;
    with it set, the run gives the clean run's figures (the baseline; the
    DEM is written in float32, hence 1 mm)."""
    from qgis.core import QgsProcessingException
    feet = 1.0 / 0.3048
    folder = str(tmp_path / "given")
    if case == "gcp_feet":
        given = _survey_with(quickbird, folder, lambda x, y, h: h * feet)
    elif case == "gcp_geoid":
        given = _survey_with(quickbird, folder, lambda x, y, h: h - float(_egm96(x, y)))
    elif case == "dem_feet":
        given = {"DEM": _dem_with(quickbird, str(tmp_path / "d.tif"), lambda x, y, h: h * feet)}
    else:
        given = {"DEM": _dem_with(quickbird, str(tmp_path / "d.tif"),
                                  lambda x, y, h: h - _egm96(x, y))}
    given.setdefault("CHECKPOINTS", quickbird["checks_in"])
    base = clean_run
    os.makedirs(tmp_path / "bad")
    with pytest.raises(QgsProcessingException, match=words):
        _run(quickbird, str(tmp_path / "bad"), **given)
    assert not os.listdir(tmp_path / "bad")
    r = _run(quickbird, str(tmp_path / "fixed"), **dict(given, **fix))
    for k in ("RMS_PLANE", "RMS_Z", "N_CHECK"):
        assert r[k] == pytest.approx(base[k], abs=1e-3), k


def test_gcp_heights_above_the_geoid_in_a_compound_crs_are_converted(provider, quickbird,
                                                                      clean_run, tmp_path):
    """GCP and check point layers in EPSG:9707 (WGS 84 + EGM96 height) with
    heights above the geoid: GCP_VERTICAL Auto reads the layer's vertical
    CRS and converts them, and the run gives the ellipsoidal run's figures
    (the baseline)."""
    given = _survey_with(quickbird, str(tmp_path / "given"),
                         lambda x, y, h: h - float(_egm96(x, y)), epsg=9707)
    base = clean_run
    log = recording_feedback()
    r = _run(quickbird, str(tmp_path / "crs"), log, **given)
    for k in ("RMS_PLANE", "RMS_Z", "N_CHECK"):
        assert r[k] == pytest.approx(base[k], abs=1e-3), k
    assert not any("geoid undulation" in w for w in log.warnings)


def test_orthorectify_checks_the_heights_under_the_footprints(provider, quickbird, tmp_path):
    """orthorectify judges the DEM as geoposition does: 400 cells of sea
    floor no image sees leave the orthoimage what the same DEM with terrain
    there gives (the baseline); the same cells under the image stop the run
    before anything is written."""
    import processing
    from osgeo import gdal
    from qgis.core import QgsProcessingException
    far = _with_corner(quickbird, str(tmp_path / "sea.tif"), -3000.0, "far")
    land = _with_corner(quickbird, str(tmp_path / "land.tif"), 100.0, "far")
    under = _with_corner(quickbird, str(tmp_path / "under.tif"), -3000.0, "under")

    def ortho(dem, out):
        return processing.run("rpcblock:orthorectify", {
            "IMAGES": [quickbird["image"]], "DEM": dem, "DEM_VERTICAL": 0, "RESOLUTION": 40.0,
            "OUTPUT_FOLDER": str(tmp_path / out)})
    assert ortho(far, "sea")["N_IMAGES"] == ortho(land, "land")["N_IMAGES"] == 1
    a, b = (gdal.Open(str(tmp_path / d / "qb02_ortho.tif")) for d in ("sea", "land"))
    assert a.GetGeoTransform() == b.GetGeoTransform()
    assert (a.ReadAsArray() == b.ReadAsArray()).all()
    with pytest.raises(QgsProcessingException, match="400 cells under the images' footprints "
                                                      "hold heights from -3000"):
        ortho(under, "under")
    assert not (tmp_path / "under").exists() or not os.listdir(tmp_path / "under")


def test_orthorectify_reads_a_dem_in_feet_with_its_unit(provider, quickbird, tmp_path):
    """The fixture's DEM written in international feet: with
    DEM_HEIGHT_UNIT=1 the orthoimage is the metre DEM's (the same grid:
    GDAL's warper places it by the footprint at the DEM's heights); read as
    metres the heights are 3.3 times too high and the grid moves."""
    import processing
    from osgeo import gdal
    from rpcblock.core.geometry.dem import write_geotiff
    feet = str(tmp_path / "dem_ft.tif")
    write_geotiff(feet, quickbird["heights"] / 0.3048, quickbird["geotransform"])

    def grid(dem, out, **unit):
        processing.run("rpcblock:orthorectify", {
            "IMAGES": [quickbird["image"]], "DEM": dem, "DEM_VERTICAL": 0, "RESOLUTION": 40.0,
            "OUTPUT_FOLDER": str(tmp_path / out), **unit})
        ds = gdal.Open(str(tmp_path / out / "qb02_ortho.tif"))
        return ds.GetGeoTransform(), (ds.RasterXSize, ds.RasterYSize)
    metres = grid(quickbird["dem_full"], "m")
    in_feet = grid(feet, "ft", DEM_HEIGHT_UNIT=1)
    assert in_feet[1] == metres[1]
    assert in_feet[0] == pytest.approx(metres[0], abs=1e-6)
    wrong = grid(feet, "wrong")
    assert abs(wrong[0][0] - metres[0][0]) > 1.0 or abs(wrong[0][3] - metres[0][3]) > 1.0
