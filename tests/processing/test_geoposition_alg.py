"""rpcblock:geoposition and its step algorithms in process, on a simulated
weak-convergence block written by rpcblock:simulateblock."""

import os

import numpy as np
import pytest

KEYS = ("RMS_X", "RMS_Y", "RMS_PLANE", "RMS_Z", "N_CHECK", "ITERATIONS", "CONVERGED", "RMS_PX")


def _params(b, tmp_path, **extra):
    p = {"IMAGES": b["images"], "MEASUREMENTS": b["measurements"], "GCPS": b["gcps"],
         "CHECKPOINTS": b["checkpoints"], "DEM": b["dem"], "DEM_SIGMA": 4.5,
         "OUTPUT_POINTS": str(tmp_path / "points.gpkg"),
         "OUTPUT_IMAGES": str(tmp_path / "images.gpkg"),
         "OUTPUT_RESIDUALS": str(tmp_path / "residuals.gpkg")}
    p.update(extra)
    return p


@pytest.mark.parametrize("method", [0, 1])
def test_geoposition_weak_block(provider, nadir_block, tmp_path, method):
    import processing
    from qgis.core import QgsVectorLayer
    res = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=method))
    for k in KEYS:
        assert res[k] is not None, k
    assert res["CONVERGED"] == 1 and res["N_CHECK"] == 18
    # Against no adjustment of the same block (the vendor RPCs, 4.83 m):
    # planar 3.07 m, planar + L1 3.06 m (ratio 0.63).
    from helpers import unadjusted_check_accuracy
    none = unadjusted_check_accuracy(nadir_block["folder"])
    assert none.n == 18 and res["RMS_PLANE"] < 0.75 * none.rms_plane, none.rms_plane
    pts = QgsVectorLayer(res["OUTPUT_POINTS"])
    names = pts.fields().names()
    for f in ("point_id", "role", "lon", "lat", "h", "n_images", "rms_px", "dx_m", "dy_m", "dh_m",
              "height_source", "dem_share"):
        assert f in names
    roles = {f["role"] for f in pts.getFeatures()}
    assert roles == {"control", "check", "tie"}
    checks = [f for f in pts.getFeatures() if f["role"] == "check"]
    rms = np.sqrt(np.mean([f["dx_m"] ** 2 + f["dy_m"] ** 2 for f in checks]))
    assert rms == pytest.approx(res["RMS_PLANE"], rel=1e-6)
    imgs = QgsVectorLayer(res["OUTPUT_IMAGES"])
    assert imgs.featureCount() == 4
    assert {"e0", "e1", "e2", "f0", "f1", "f2", "rms_px"} <= set(imgs.fields().names())
    resid = QgsVectorLayer(res["OUTPUT_RESIDUALS"])
    assert {"v_sample_px", "v_line_px", "flagged"} <= set(resid.fields().names())


def test_bundle_refuses_the_weak_block(provider, nadir_block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="Weak convergence geometry.*METHOD 3"):
        processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=2))


def test_default_is_the_adaptive_method(provider, nadir_block, tmp_path):
    """Without METHOD: the adaptive method (3), with its estimated sigmas and
    where each height came from; on this nadir-only block the heights of the
    tie and check points come from the DEM, the GCPs' from their survey, and
    the planimetry is at least as good as the planar adjustment's (its
    weak-geometry limit; better here, 2.97 against 3.07 m, by the estimated
    prior of the linear bias terms)."""
    import processing
    from qgis.core import QgsVectorLayer
    res = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path))
    (tmp_path / "p").mkdir()
    planar = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "p",
                                                            METHOD=0))
    (tmp_path / "a").mkdir()
    fixed = processing.run("rpcblock:adaptiveadjustment", _params(nadir_block, tmp_path / "a"))
    assert res["CONVERGED"] == 1
    assert res["RMS_PLANE"] == pytest.approx(fixed["RMS_PLANE"], rel=1e-9)
    assert res["RMS_PLANE"] <= planar["RMS_PLANE"]
    assert 0.1 < res["SIGMA_PX"] < 1.0 and 0.5 < res["SIGMA_DEM_M"] < 20.0
    assert planar["SIGMA_DEM_M"] is None
    pts = list(QgsVectorLayer(res["OUTPUT_POINTS"]).getFeatures())
    source = {(f["role"], f["height_source"]) for f in pts}
    assert source == {("control", "survey"), ("check", "dem"), ("tie", "dem")}
    assert all(f["dem_share"] > 0.95 for f in pts if f["role"] != "control")
    # The DEM correction from the 8 GCPs; none when asked for none.
    assert abs(res["DEM_BIAS_M"]) > 0.5
    (tmp_path / "n").mkdir()
    none = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "n",
                                                          DEM_CORRECTION=2))
    assert none["DEM_BIAS_M"] == 0.0 and none["RMS_Z"] != res["RMS_Z"]


def test_planar_then_l1_chain_like_the_modeler(provider, nadir_block, tmp_path):
    import processing
    for sub in ("a", "b", "c"):
        (tmp_path / sub).mkdir()
    a = processing.run("rpcblock:planaradjustment", _params(nadir_block, tmp_path / "a"))
    b = processing.run("rpcblock:l1refinement", dict(
        _params(nadir_block, tmp_path / "b"), START_POINTS=a["OUTPUT_POINTS"],
        START_IMAGES=a["OUTPUT_IMAGES"]))
    direct = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "c", METHOD=1))
    assert b["RMS_PLANE"] == pytest.approx(direct["RMS_PLANE"], abs=0.02)
    assert b["RMS_Z"] == pytest.approx(direct["RMS_Z"], abs=0.05)


def test_blunders_are_flagged_in_the_residuals(provider, nadir_block, tmp_path):
    import processing
    from qgis.core import QgsVectorLayer
    lines = open(nadir_block["measurements"]).read().splitlines()
    rng = np.random.default_rng(9)
    tie_rows = [i for i, r in enumerate(lines) if r.startswith("T")]
    bad = set(rng.choice(tie_rows, max(1, len(tie_rows) // 20), replace=False).tolist())
    out = [lines[0]]
    for i, r in enumerate(lines[1:], start=1):
        if i in bad:
            p, img, s, l = r.split(",")
            r = f"{p},{img},{float(s) + rng.uniform(20, 100):.4f},{l}"
        out.append(r)
    path = str(tmp_path / "dirty.csv")
    open(path, "w").write("\n".join(out) + "\n")
    clean = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=1))
    os.makedirs(tmp_path / "d")
    dirty = processing.run("rpcblock:geoposition", _params(
        dict(nadir_block, measurements=path), tmp_path / "d", METHOD=1))
    assert dirty["RMS_PLANE"] <= 1.10 * clean["RMS_PLANE"]
    rows = list(QgsVectorLayer(dirty["OUTPUT_RESIDUALS"]).getFeatures())
    flagged = {(f["point_id"], f["image_id"]) for f in rows if f["flagged"]}
    unresolved = {(f["point_id"], f["image_id"]) for f in rows if f["unresolved"]}
    expected = {tuple(lines[i].split(",")[:2]) for i in bad}
    # Every blunder is named (without removal, both measurements of a
    # two-image tie point are: either may be the wrong one), or left out with
    # a point that cannot tell which of its measurements is wrong; a row is
    # never both.
    assert expected <= flagged | unresolved and not flagged & unresolved


def test_intersection_angles_table(provider, nadir_block, tmp_path):
    import processing
    res = processing.run("rpcblock:intersectionangles", {
        "IMAGES": nadir_block["images"], "MEASUREMENTS": nadir_block["measurements"],
        "OUTPUT": str(tmp_path / "angles.gpkg")})
    assert 0.002 < res["MIN_ANGLE"] < 0.01 and 2.0 < res["MAX_ANGLE"] < 3.0


OUTPUT_FILES = ("points.gpkg", "images.gpkg", "residuals.gpkg", "report.html", "rpc")


@pytest.mark.parametrize("at", [0.0, 30.0, 60.0])
def test_cancellation_stops_the_run_and_writes_nothing(provider, nadir_block, tmp_path, at):
    """Cancelled before the start, during the planar adjustment, during the
    L1 refinement (progress in percent): the run reports the cancellation and
    no output file exists."""
    import processing
    from qgis.core import QgsProcessingException, QgsProcessingFeedback
    feedback = QgsProcessingFeedback()
    if at == 0.0:
        feedback.cancel()
    else:
        feedback.progressChanged.connect(lambda v: feedback.cancel() if v >= at else None)
    with pytest.raises(QgsProcessingException, match="[Cc]ancel"):
        processing.run("rpcblock:geoposition", _params(
            nadir_block, tmp_path, METHOD=1, OUTPUT_REPORT=str(tmp_path / "report.html"),
            OUTPUT_RPC_FOLDER=str(tmp_path / "rpc")), feedback=feedback)
    assert not [f for f in OUTPUT_FILES if os.path.exists(tmp_path / f)]


def test_refined_rpcs_from_geoposition_and_exportrpc(provider, nadir_block, tmp_path):
    import processing
    from osgeo import gdal
    res = processing.run("rpcblock:geoposition", _params(
        nadir_block, tmp_path, METHOD=0, OUTPUT_RPC_FOLDER=str(tmp_path / "rpc")))
    written = sorted(os.listdir(tmp_path / "rpc"))
    assert len([n for n in written if n.endswith(".vrt")]) == 4
    assert len([n for n in written if n.endswith("_RPC.TXT")]) == 4
    for n in written:
        if n.endswith(".vrt"):
            assert len(gdal.Open(str(tmp_path / "rpc" / n)).GetMetadata("RPC")) >= 14
    ex = processing.run("rpcblock:exportrpc", {
        "IMAGES": nadir_block["images"], "IMAGE_PARAMS": res["OUTPUT_IMAGES"],
        "OUTPUT_RPC_FOLDER": str(tmp_path / "rpc2")})
    assert ex["N_IMAGES"] == 4 and ex["MAX_FIT_ERROR_PX"] < 0.01
    a = open(tmp_path / "rpc" / written[0]).read()
    b = open(tmp_path / "rpc2" / written[0]).read()
    assert a == b
    # A second run on the refined images finds (almost) nothing left to correct.
    images2 = sorted(str(tmp_path / "rpc" / n) for n in written if n.endswith(".vrt"))
    res2 = processing.run("rpcblock:geoposition", _params(
        dict(nadir_block, images=images2), tmp_path / "second" if (tmp_path / "second").mkdir()
        is None else tmp_path, METHOD=0))
    assert res2["RMS_PLANE"] == pytest.approx(res["RMS_PLANE"], abs=0.1)


def test_html_report(provider, nadir_block, tmp_path):
    import processing
    path = str(tmp_path / "report.html")
    res = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=1,
                                                         OUTPUT_REPORT=path))
    text = open(res["OUTPUT_REPORT"], encoding="utf-8").read()
    for words in ("Check-point accuracy", "Intersection angles", "Image parameters",
                  "Convergence", "Flagged measurements", "Warnings", "data:image/png;base64"):
        assert words in text, words
    assert text.count("data:image/png;base64") >= 3     # vectors, boxes, convergence
    assert f"{res['RMS_PLANE']:.2f}" in text


def test_points_style_colours_roles_and_draws_error_arrows(provider, nadir_block, tmp_path):
    import processing
    from qgis.core import QgsExpression, QgsVectorLayer
    from rpcblock.algorithms.styles import error_arrow_expression, points_renderer
    res = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=0))
    layer = QgsVectorLayer(res["OUTPUT_POINTS"])
    layer.setRenderer(points_renderer(200.0))
    r = layer.renderer()
    assert r.classAttribute() == "role"
    cats = r.categories()      # keep the copies alive: symbol() points into them
    assert [c.value() for c in cats] == ["control", "reference", "check", "tie"]
    check = cats[2].symbol()
    assert check.symbolLayerCount() == 2
    assert "dx_m" in check.symbolLayer(1).geometryExpression()
    assert not QgsExpression(error_arrow_expression(200.0)).hasParserError()
    assert os.path.exists(os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__)))), "styles", "adjusted_points.qml"))


def _gcp_layer(path, rows, with_z=True, epsg=4326, id_type="str"):
    """A GCP GeoPackage of ``rows`` (point_id, lon, lat, h; degrees, metres),
    the points re-projected to ``epsg``; ``id_type`` "real" writes the ids
    as a Real field."""
    from osgeo import ogr, osr
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(path)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    wgs = osr.SpatialReference()
    wgs.ImportFromEPSG(4326)
    wgs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    to = osr.CoordinateTransformation(wgs, srs) if epsg != 4326 else None
    lyr = ds.CreateLayer("g", srs, ogr.wkbPoint25D if with_z else ogr.wkbPoint)
    lyr.CreateField(ogr.FieldDefn("point_id", ogr.OFTReal if id_type == "real" else
                                  ogr.OFTString))
    for pid, lon, lat, h in rows:
        x, y = to.TransformPoint(lon, lat)[:2] if to else (lon, lat)
        f = ogr.Feature(lyr.GetLayerDefn())
        f.SetField("point_id", pid)
        g = ogr.Geometry(ogr.wkbPoint25D if with_z else ogr.wkbPoint)
        if with_z:
            g.AddPoint(x, y, h)
        else:
            g.AddPoint_2D(x, y)
        f.SetGeometry(g)
        lyr.CreateFeature(f)
    ds = None
    return path


@pytest.mark.parametrize("case,words", [
    ("conflicting", "appears twice with different coordinates"), ("no_height", "has no height")])
def test_bad_gcp_layers_are_named(provider, nadir_block, tmp_path, case, words):
    import processing
    from qgis.core import QgsProcessingException, QgsVectorLayer
    src = {f["point_id"]: f.geometry().constGet() for f in QgsVectorLayer(
        nadir_block["gcps"]).getFeatures()}
    rows = [(k, p.x(), p.y(), p.z()) for k, p in src.items()]
    with_z = True
    if case == "conflicting":
        rows.append((rows[0][0], rows[0][1] + 1e-4, rows[0][2], rows[0][3]))
    else:
        with_z = False
    path = _gcp_layer(str(tmp_path / "g.gpkg"), rows, with_z)
    with pytest.raises(QgsProcessingException, match=words):
        processing.run("rpcblock:geoposition", _params(dict(nadir_block, gcps=path), tmp_path,
                                                       GCP_HEIGHT_FIELD=""))
    assert not os.path.exists(tmp_path / "points.gpkg")


def _gcp_rows(nadir_block):
    from qgis.core import QgsVectorLayer
    return [(f["point_id"], f.geometry().constGet().x(), f.geometry().constGet().y(),
             f.geometry().constGet().z()) for f in QgsVectorLayer(nadir_block["gcps"]).getFeatures()]


def test_gcps_in_a_projected_crs_are_transformed(provider, nadir_block, tmp_path):
    """The same GCPs in UTM give the same adjustment as in EPSG:4326."""
    import processing
    rows = _gcp_rows(nadir_block)
    zone = int((rows[0][1] + 180) // 6) + 1
    utm = _gcp_layer(str(tmp_path / "utm.gpkg"), rows, epsg=32600 + zone)
    os.makedirs(tmp_path / "a")
    os.makedirs(tmp_path / "b")
    a = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "a", METHOD=0))
    b = processing.run("rpcblock:geoposition", _params(dict(nadir_block, gcps=utm),
                                                       tmp_path / "b", METHOD=0))
    assert b["RMS_PLANE"] == pytest.approx(a["RMS_PLANE"], abs=1e-3)


def _memory_layer(rows, crs):
    """A GCP memory layer (coordinates in degrees as given) with ``crs``, a
    QgsCoordinateReferenceSystem (invalid: a layer without CRS)."""
    from qgis.core import QgsFeature, QgsGeometry, QgsPoint, QgsVectorLayer
    layer = QgsVectorLayer("PointZ?field=point_id:string", "gcps", "memory")
    layer.setCrs(crs)
    feats = []
    for pid, lon, lat, h in rows:
        f = QgsFeature(layer.fields())
        f.setAttributes([pid])
        f.setGeometry(QgsGeometry(QgsPoint(lon, lat, h)))
        feats.append(f)
    layer.dataProvider().addFeatures(feats)
    return layer


@pytest.mark.parametrize("proj,words", [
    (None, "has no valid CRS"),
    ("+proj=longlat +ellps=GRS80 +nadgrids=rpcblock_missing_grid.gsb +no_defs",
     "cannot be transformed to EPSG:4326")])
def test_gcps_in_a_crs_without_transform_are_refused(provider, nadir_block, tmp_path, proj, words):
    """A layer without CRS, and one whose datum shift needs a grid that is not
    installed: a clear error naming the layer (and the point), no output."""
    import processing
    from qgis.core import QgsCoordinateReferenceSystem, QgsProcessingException
    crs = QgsCoordinateReferenceSystem.fromProj(proj) if proj else QgsCoordinateReferenceSystem()
    assert crs.isValid() == (proj is not None)
    layer = _memory_layer(_gcp_rows(nadir_block), crs)
    with pytest.raises(QgsProcessingException, match=words) as err:
        processing.run("rpcblock:geoposition", _params(dict(nadir_block, gcps=layer), tmp_path,
                                                       METHOD=0))
    assert "GCPS" in str(err.value)
    assert not os.path.exists(tmp_path / "points.gpkg")


def test_data_as_delivered_warn_and_adjust_like_the_clean_data(provider, nadir_block, tmp_path):
    """Rows written twice, a tie point seen once, a row of an image not given
    and a GCP nobody measured: the run goes on, gives the clean run's result
    (none of them carries information), lists every row with its status and
    the anomalies in the report's Data section; STRICT stops instead. The
    residuals go to a GeoPackage next to the report (once written without
    its table)."""
    import csv

    import processing
    from qgis.core import QgsProcessingException, QgsVectorLayer
    rows = list(csv.reader(open(nadir_block["measurements"])))
    body = rows[1:]
    messy = str(tmp_path / "messy.csv")
    with open(messy, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(rows[0])
        w.writerows(body + body[:30] + [["LONE", body[0][1], "100", "100"],
                                        [body[0][0], "NOT_GIVEN", "10", "10"]])
    gcps = _gcp_rows(nadir_block) + [("NOWHERE", 116.2, 38.6, 10.0)]
    gcp_path = _gcp_layer(str(tmp_path / "g.gpkg"), gcps)
    (tmp_path / "clean").mkdir()
    clean = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "clean",
                                                           METHOD=0))
    report = str(tmp_path / "report.html")
    # An image without measurements (a copy of one, RPC-only, under another
    # name) and one image given twice.
    import shutil
    extra = str(tmp_path / "EXTRA.vrt")
    shutil.copy(nadir_block["images"][0], extra)
    images = nadir_block["images"] + [nadir_block["images"][0], extra]
    res = processing.run("rpcblock:geoposition", _params(
        dict(nadir_block, measurements=messy, gcps=gcp_path, images=images), tmp_path,
        METHOD=0, GCP_HEIGHT_FIELD="", OUTPUT_REPORT=report,
        OUTPUT_RPC_FOLDER=str(tmp_path / "rpc")))
    for k in ("RMS_PLANE", "RMS_Z", "RMS_PX", "ITERATIONS"):
        assert res[k] == pytest.approx(clean[k], rel=1e-9, abs=1e-12), k
    assert res["N_ANOMALIES"] == 5 and clean["N_ANOMALIES"] == 0
    assert res["RMS_PX_ALL"] >= res["RMS_PX"]
    resid = QgsVectorLayer(res["OUTPUT_RESIDUALS"])
    assert resid.isValid() and resid.featureCount() == len(body) + 32
    status = [f["status"] for f in resid.getFeatures()]
    assert status.count("used") == len(body) - _lone_rows(body)
    assert status.count("dropped: identical duplicate") == 30
    assert status.count("ignored: image not given") == 1
    pts = {f["point_id"]: f["status"] for f in QgsVectorLayer(res["OUTPUT_POINTS"]).getFeatures()}
    assert pts["NOWHERE"] == "ignored: no measurement" and pts["LONE"].startswith("excluded")
    html = open(report).read()
    data = html[html.index("<h2>Data</h2>"):html.index("<h2>Check-point")]
    for words in ("identical duplicate rows", "NOT_GIVEN", "LONE", "NOWHERE", "EXTRA"):
        assert words in data, words
    # The refined RPCs of the images with measurements only.
    assert sorted(os.listdir(tmp_path / "rpc")) == sorted(
        os.path.basename(i)[:-4] + ext for i in nadir_block["images"]
        for ext in ("_RPC.TXT", ".vrt"))
    (tmp_path / "strict").mkdir()
    with pytest.raises(QgsProcessingException, match="Strict intake"):
        processing.run("rpcblock:geoposition", _params(
            dict(nadir_block, measurements=messy), tmp_path / "strict", STRICT=True))
    assert not os.path.exists(tmp_path / "strict" / "points.gpkg")


def _lone_rows(body):
    """Rows of the simulated table whose tie point is seen in one image (the
    simulator writes them; the intake excludes them)."""
    count = {}
    for r in body:
        count[r[0]] = count.get(r[0], 0) + 1
    return sum(1 for r in body if count[r[0]] == 1 and r[0].startswith("T"))


def test_ids_and_fields_as_other_tools_write_them(provider, nadir_block, tmp_path):
    """GCP ids in a Real field (1.0) match the measurements' "1"; field
    names that differ only in case are found: the run equals the one on the
    tidy inputs."""
    import csv

    import processing
    rows = list(csv.reader(open(nadir_block["measurements"])))
    gcps = _gcp_rows(nadir_block)
    number = {pid: str(k + 1) for k, (pid, *_rest) in enumerate(gcps)}
    out = str(tmp_path / "m.csv")
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([h.upper() for h in rows[0]])
        w.writerows([[number.get(r[0], r[0])] + r[1:] for r in rows[1:]])
    real = _gcp_layer(str(tmp_path / "g.gpkg"),
                      [(float(number[p]), x, y, z) for p, x, y, z in gcps], id_type="real")
    (tmp_path / "a").mkdir()
    tidy = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path / "a", METHOD=0))
    res = processing.run("rpcblock:geoposition", _params(
        dict(nadir_block, measurements=out, gcps=real), tmp_path, METHOD=0, GCP_HEIGHT_FIELD=""))
    for k in ("RMS_PLANE", "RMS_Z", "RMS_PX"):
        assert res[k] == pytest.approx(tidy[k], rel=1e-9), k
    assert res["N_ANOMALIES"] == 0


def test_images_from_a_folder_or_a_list_file_give_the_layers_result(provider, nadir_block,
                                                                     tmp_path):
    """IMAGE_LIST (a folder, or a text file of relative paths) reads the RPCs
    through GDAL without QGIS layers: the same run as with IMAGES. A raster
    without RPCs in the folder is skipped with a warning; a list line naming
    no file is an error with its line number."""
    import shutil

    import processing
    from qgis.core import QgsProcessingException
    base = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=0))
    folder = tmp_path / "imgs"
    shutil.copytree(os.path.join(nadir_block["folder"], "images"), folder)
    shutil.copy(nadir_block["dem"], folder / "a_dem_without_rpc.tif")
    listing = tmp_path / "list" / "images.txt"
    listing.parent.mkdir()
    listing.write_text("# the block\n\n" + "\n".join(
        os.path.relpath(p, listing.parent) for p in nadir_block["images"]) + "\n")
    for k, source in enumerate((str(folder), str(listing))):
        out = tmp_path / f"run{k}"
        out.mkdir()
        p = _params(nadir_block, out, METHOD=0, IMAGE_LIST=source)
        del p["IMAGES"]
        res = processing.run("rpcblock:geoposition", p)
        for k in ("RMS_PLANE", "RMS_Z", "RMS_PX", "ITERATIONS"):
            assert res[k] == base[k], (source, k)
    listing.write_text(listing.read_text() + "missing.tif\n")
    p = _params(nadir_block, tmp_path, METHOD=0, IMAGE_LIST=str(listing))
    del p["IMAGES"]
    with pytest.raises(QgsProcessingException, match=r"line 7: no file missing\.tif"):
        processing.run("rpcblock:geoposition", p)
    p = _params(nadir_block, tmp_path, METHOD=0)
    del p["IMAGES"]
    with pytest.raises(QgsProcessingException, match="No image given"):
        processing.run("rpcblock:geoposition", p)


def test_csv_outputs_write_integers_as_integers(provider, nadir_block, tmp_path):
    """GDAL's CSV driver quotes the numbers of integer fields unless told
    otherwise, and QGIS then reads those columns back as text."""
    import csv

    import processing
    from qgis.core import QgsVectorLayer
    res = processing.run("rpcblock:geoposition", _params(
        nadir_block, tmp_path, METHOD=0, OUTPUT_POINTS=str(tmp_path / "p.csv"),
        OUTPUT_IMAGES=str(tmp_path / "i.csv"), OUTPUT_RESIDUALS=str(tmp_path / "r.csv")))
    for key, name, ints in (("OUTPUT_IMAGES", "i.csv", ("n_measurements", "converged")),
                            ("OUTPUT_RESIDUALS", "r.csv", ("flagged", "unresolved")),
                            ("OUTPUT_POINTS", "p.csv", ("n_images",))):
        text = (tmp_path / name).read_text()
        header = next(csv.reader([text.splitlines()[0]]))
        first = text.splitlines()[1].split(",")
        for field in ints:
            assert not first[header.index(field)].startswith('"'), (name, field)
        layer = QgsVectorLayer(f"file://{tmp_path / name}?type=csv&detectTypes=yes"
                               "&geomType=none", "t", "delimitedtext")
        assert layer.isValid()
        for field in ints:
            # QGIS 3.34 and later detect a column of 0 and 1 as booleans.
            f = layer.fields().field(field)
            assert f.typeName().lower().startswith("int") or f.typeName().lower() == "bool", \
                (name, field, f.typeName())


def test_measurements_read_from_a_csv_path_equal_those_read_from_a_layer(provider, nadir_block,
                                                                         tmp_path):
    """A CSV file given by its path is read directly (the fast path for large
    tables); the same file as a QGIS layer goes through QGIS's features:
    the same run. A GeoPackage table of the same rows too."""
    import processing
    from osgeo import gdal
    from qgis.core import QgsVectorLayer
    base = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=0))
    layer = QgsVectorLayer(nadir_block["measurements"], "measurements", "ogr")
    assert layer.isValid()
    gpkg = str(tmp_path / "measurements.gpkg")
    gdal.VectorTranslate(gpkg, nadir_block["measurements"], format="GPKG")
    for k, source in enumerate((layer, gpkg)):
        out = tmp_path / f"layer{k}"
        out.mkdir()
        res = processing.run("rpcblock:geoposition", _params(nadir_block, out, METHOD=0,
                                                             MEASUREMENTS=source))
        for key in ("RMS_PLANE", "RMS_Z", "RMS_PX", "ITERATIONS", "N_CHECK"):
            assert res[key] == base[key], (k, key)


def test_a_semicolon_separated_table_still_goes_through_qgis(provider, nadir_block, tmp_path):
    """The direct CSV reader takes comma-separated files only; a file with
    another separator (GDAL detects it) is read by QGIS as before."""
    import processing
    base = processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=0))
    text = open(nadir_block["measurements"]).read().replace(",", ";")
    path = tmp_path / "semicolon.csv"
    path.write_text(text)
    out = tmp_path / "semi"
    out.mkdir()
    res = processing.run("rpcblock:geoposition", _params(nadir_block, out, METHOD=0,
                                                         MEASUREMENTS=str(path)))
    assert res["RMS_PLANE"] == base["RMS_PLANE"] and res["ITERATIONS"] == base["ITERATIONS"]


def test_the_dialog_hears_of_an_html_report_only_after_a_run_that_wrote_one(provider, nadir_block,
                                                                            tmp_path):
    """QGIS's dialog says "HTML output has been generated" when
    hasHtmlOutputs() is true, also after a failed run. The report stays
    declared as an HTML output (the results viewer lists it), but
    hasHtmlOutputs() is true only after a run that wrote it: false after a
    run without the report and after a failed one. A dialog holds its own
    algorithm and runs copies of it (as processing.run does with one), so
    the answer is that object's: another geoposition has run nothing."""
    import processing
    from qgis.core import QgsApplication, QgsProcessingException, QgsProcessingOutputHtml
    registry = QgsApplication.processingRegistry()
    alg = registry.createAlgorithmById("rpcblock:geoposition")
    assert any(isinstance(o, QgsProcessingOutputHtml) for o in alg.outputDefinitions())
    for sub in "abc":
        (tmp_path / sub).mkdir()
    processing.run(alg, _params(nadir_block, tmp_path / "a"))
    assert not alg.hasHtmlOutputs()
    report = str(tmp_path / "b" / "report.html")
    processing.run(alg, _params(nadir_block, tmp_path / "b", OUTPUT_REPORT=report))
    assert os.path.exists(report) and alg.hasHtmlOutputs()
    assert not registry.createAlgorithmById("rpcblock:geoposition").hasHtmlOutputs()
    # A run that fails inside the algorithm (no measurement names an image
    # of the block), as a dialog run fails.
    with open(nadir_block["measurements"]) as f:
        rows = f.read().splitlines()
    head = rows[0].split(",")
    col = head.index("image_id")
    moved = tmp_path / "c" / "elsewhere.csv"
    moved.write_text("\n".join([rows[0]] + [",".join(
        "IMG_NOT_IN_BLOCK" if k == col else v for k, v in enumerate(r.split(",")))
        for r in rows[1:]]) + "\n")
    bad = _params(nadir_block, tmp_path / "c", OUTPUT_REPORT=str(tmp_path / "c" / "r.html"),
                  MEASUREMENTS=str(moved))
    with pytest.raises(QgsProcessingException, match="IMG_NOT_IN_BLOCK|image"):
        processing.run(alg, bad)
    assert not alg.hasHtmlOutputs()


@pytest.mark.parametrize("with_checks", [True, False])
def test_the_loaded_points_style_scales_arrows_only_with_check_points(provider, nadir_block,
                                                                      tmp_path, with_checks):
    """The style QGIS applies on loading the adjusted points: with check
    points their arrows carry a factor and a scale in metres in the legend;
    without any, the check class has neither (a factor made from no error
    read "check x1e+07")."""
    import processing
    from qgis.core import (QgsProcessingContext, QgsProcessingOutputLayerDefinition, QgsProject,
                           QgsVectorLayer)
    params = _params(nadir_block, tmp_path, METHOD=0, OUTPUT_POINTS=QgsProcessingOutputLayerDefinition(
        str(tmp_path / "points.gpkg"), QgsProject.instance()))
    if not with_checks:
        del params["CHECKPOINTS"]
    context = QgsProcessingContext()
    res = processing.run("rpcblock:geoposition", params, context=context)
    assert (res["N_CHECK"] > 0) == with_checks
    import gc
    gc.collect()     # the algorithm that ran is gone; the context keeps the styler
    details = context.layerToLoadOnCompletionDetails(res["OUTPUT_POINTS"])
    assert details.name == "Adjusted points"
    layer = QgsVectorLayer(res["OUTPUT_POINTS"])
    details.postProcessor().postProcessLayer(layer, context, None)
    cats = layer.renderer().categories()
    check = next(c for c in cats if c.value() == "check")
    assert ("\u00d7" in check.label()) == with_checks, check.label()
    assert check.symbol().symbolLayerCount() == (2 if with_checks else 1)
    if with_checks:
        factor = float(check.label().split("\u00d7")[1].split(",")[0])
        assert 1 <= factor <= 1e5, check.label()


@pytest.mark.parametrize("method", [0, 3])
def test_the_bias_model_chosen_by_default_is_reported(provider, nadir_block, tmp_path, method):
    """BIAS_MODEL left out is Auto: the report says which model and the
    leave-one-out error of every candidate; an explicit model is kept as
    given, and the chosen one is no worse at the check points than the
    affine model forced (the old default), on the planar and the adaptive
    method alike."""
    import processing
    auto = processing.run("rpcblock:geoposition", _params(
        nadir_block, tmp_path, METHOD=method, OUTPUT_REPORT=str(tmp_path / "auto.html")))
    text = open(auto["OUTPUT_REPORT"], encoding="utf-8").read()
    row = text.split("Bias model</th><td>")[1].split("</td>")[0]
    assert "leave-one-out errors of the 8 GCPs" in row
    assert all(n in row for n in ("shift", "shift + drift", "affine"))
    (tmp_path / "b").mkdir()
    affine = processing.run("rpcblock:geoposition", _params(
        nadir_block, tmp_path / "b", METHOD=method, BIAS_MODEL=2,
        OUTPUT_REPORT=str(tmp_path / "b" / "affine.html")))
    text = open(affine["OUTPUT_REPORT"], encoding="utf-8").read()
    assert text.split("Bias model</th><td>")[1].split("</td>")[0] == "affine"
    assert auto["RMS_PLANE"] <= 1.02 * affine["RMS_PLANE"]


def test_the_log_times_the_stages_and_the_whole_run(provider, nadir_block, tmp_path):
    """The "Timing:" line ends with the algorithm's own time, which covers
    every stage it lists and no more than the call that ran it (what
    bench/qgis_process_scale.py reads)."""
    import re
    import time

    import processing
    from helpers import recording_feedback
    feedback = recording_feedback()
    t0 = time.perf_counter()
    processing.run("rpcblock:geoposition", _params(nadir_block, tmp_path, METHOD=0),
                   feedback=feedback)
    wall = time.perf_counter() - t0
    timing = [line for line in feedback.infos if line.startswith("Timing: ")]
    assert len(timing) == 1
    parts = dict((m.group(1), float(m.group(2))) for m in (
        re.match(r"(.*) ([0-9.]+) s$", p) for p in timing[0][len("Timing: "):].split(", ")))
    assert list(parts)[-1] == "algorithm" and "writing the outputs" in parts
    stages = sum(v for k, v in parts.items() if k != "algorithm")
    # Each figure is rounded to 0.01 s.
    assert stages - 0.005 * len(parts) <= parts["algorithm"] <= wall + 0.005
