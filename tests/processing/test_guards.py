"""Bad and awkward inputs, as a hostile but realistic user gives them: every
case ends with a message that names the culprit (an error, or a warning on a
run that goes on), no Python traceback, and no file left behind."""

import csv
import os
import shutil

import numpy as np
import pytest
from helpers import recording_feedback


@pytest.fixture(scope="module")
def block(nadir_block):
    return nadir_block


def _geo(b, out, **extra):
    p = {"IMAGES": b["images"], "MEASUREMENTS": b["measurements"], "GCPS": b["gcps"],
         "CHECKPOINTS": b["checkpoints"], "DEM": b["dem"], "DEM_VERTICAL": 0,
         "OUTPUT_POINTS": str(out / "points.gpkg")}
    p.update(extra)
    return p


def _readlink(path):
    try:
        return os.readlink(path)
    except OSError:
        return None


def _rows(b):
    return list(csv.reader(open(b["measurements"])))


def _write_csv(path, rows):
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return str(path)


def _gcps(b, path, swap=False, scale=1.0):
    from osgeo import ogr, osr
    src = ogr.Open(b["gcps"])
    lyr = src.GetLayer(0)
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(path))
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(4326)
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    out = ds.CreateLayer("g", srs, ogr.wkbPoint25D)
    out.CreateField(ogr.FieldDefn("point_id", ogr.OFTString))
    for f in lyr:
        g = f.GetGeometryRef()
        x, y, z = g.GetX(), g.GetY(), g.GetZ()
        if swap:
            x, y = y, x
        n = ogr.Feature(out.GetLayerDefn())
        n.SetField("point_id", f.GetField("point_id"))
        p = ogr.Geometry(ogr.wkbPoint25D)
        p.AddPoint(x, y, z * scale)
        n.SetGeometry(p)
        out.CreateFeature(n)
    ds = None
    return str(path)


def _dem(b, path, fn):
    """A copy of the block's DEM with its heights passed through ``fn``
    (no nodata flag)."""
    from osgeo import gdal
    src = gdal.Open(b["dem"])
    z = src.GetRasterBand(1).ReadAsArray().astype(np.float32)
    ds = gdal.GetDriverByName("GTiff").Create(str(path), src.RasterXSize, src.RasterYSize, 1,
                                              gdal.GDT_Float32)
    ds.SetGeoTransform(src.GetGeoTransform())
    ds.SetProjection(src.GetProjection())
    ds.GetRasterBand(1).WriteArray(fn(z))
    ds = None
    return str(path)


def _cases(b, tmp):
    """(case, algorithm, parameters, what must be said, error?)."""
    rows = _rows(b)
    head, body = rows[0], rows[1:]
    swapped = _write_csv(tmp / "swapped.csv", [head] + [[r[0], r[1], r[3], r[2]] for r in body])
    empty = tmp / "empty.csv"
    empty.write_text("")
    broken = tmp / "broken.vrt"
    broken.write_text("<VRTDataset rasterXSize=")
    under_file = os.path.join(b["measurements"], "sub")
    yield ("output is the measurements", "geoposition",
           _geo(b, tmp, OUTPUT_IMAGES=b["measurements"]),
           "would overwrite the input MEASUREMENTS", True)
    yield ("output is the GCP layer", "geoposition", _geo(b, tmp, OUTPUT_POINTS=b["gcps"]),
           "would overwrite the input GCPS", True)
    yield ("RPC folder is the images' folder", "geoposition",
           _geo(b, tmp, OUTPUT_RPC_FOLDER=os.path.dirname(b["images"][0])),
           "is the folder of the input images", True)
    yield ("report in a missing folder", "geoposition",
           _geo(b, tmp, OUTPUT_REPORT=str(tmp / "nowhere" / "r.html")), "does not exist", True)
    yield ("report is a folder", "geoposition", _geo(b, tmp, OUTPUT_REPORT=str(tmp)),
           "is a folder; give a file name", True)
    yield ("table in a missing folder", "geoposition",
           _geo(b, tmp, OUTPUT_IMAGES=str(tmp / "nowhere" / "i.csv")), "does not exist", True)
    yield ("RPC folder under a file", "geoposition", _geo(b, tmp, OUTPUT_RPC_FOLDER=under_file),
           "lies under the file", True)
    yield ("two outputs on one file", "geoposition",
           _geo(b, tmp, OUTPUT_IMAGES=str(tmp / "points.gpkg")), "are the same file", True)
    yield ("DEM_SIGMA nan", "geoposition", _geo(b, tmp, DEM_SIGMA=float("nan")),
           "must be a finite number", True)
    yield ("MAX_ITERATIONS absurd", "geoposition", _geo(b, tmp, MAX_ITERATIONS=99999999999999),
           "MAX_ITERATIONS", True)
    yield ("0-byte measurements", "geoposition", _geo(b, tmp, MEASUREMENTS=str(empty)),
           "is empty", True)
    yield ("corrupted image VRT", "geoposition", _geo(b, tmp, IMAGES=[str(broken)]),
           "broken.vrt", True)
    yield ("missing image path", "geoposition", _geo(b, tmp, IMAGES=[str(tmp / "gone.tif")]),
           "gone.tif does not exist", True)
    yield ("GCP lon/lat swapped", "geoposition",
           _geo(b, tmp, GCPS=_gcps(b, tmp / "swap.gpkg", swap=True), GCP_HEIGHT_FIELD=""),
           "outside ±90 degrees", True)
    yield ("sample and line columns swapped", "geoposition",
           _geo(b, tmp, MEASUREMENTS=swapped), "look swapped", True)
    yield ("SAMPLE_FIELD = LINE_FIELD", "geoposition",
           _geo(b, tmp, SAMPLE_FIELD="line", LINE_FIELD="line"), "are the same field", True)
    yield ("DEM heights out of range", "geoposition",
           _geo(b, tmp, DEM=_dem(b, tmp / "huge.tif", lambda z: z + 20000.0)),
           "outside -500 to 9000 m", True)
    yield ("all-nodata DEM", "geoposition",
           _geo(b, tmp, DEM=_dem(b, tmp / "void.tif", lambda z: np.full_like(z, -32768.0))),
           "holds no valid height", True)
    yield ("DEM voids -32768 without nodata flag", "geoposition",
           _geo(b, tmp, DEM=_dem(b, tmp / "voids.tif",
                                 lambda z: np.where(np.arange(z.shape[1]) < 3, -32768.0, z))),
           "a void value: they are taken as nodata", False)
    yield ("GCP heights in feet", "geoposition",
           _geo(b, tmp, GCPS=_gcps(b, tmp / "feet.gpkg", scale=1 / 0.3048), GCP_HEIGHT_FIELD=""),
           "look like feet", True)
    yield ("DEM all zeros", "geoposition",
           _geo(b, tmp, DEM=_dem(b, tmp / "zero.tif", lambda z: np.zeros_like(z))),
           "0 m everywhere", False)
    yield ("free network", "geoposition", _geo(b, tmp, GCPS=None), "free network", False)
    yield ("iteration limit", "geoposition",
           _geo(b, tmp, MAX_ITERATIONS=1, OUTPUT_RPC_FOLDER=str(tmp / "rpc")),
           "did NOT converge", False)


@pytest.mark.parametrize("index", range(23))
def test_bad_geoposition_inputs(provider, block, tmp_path, capfd, index):
    import processing
    from qgis.core import QgsProcessingException
    cases = list(_cases(block, tmp_path))
    assert len(cases) == 23
    name, alg, params, words, error = cases[index]
    before = set(os.listdir(tmp_path))
    fb = recording_feedback()
    if error:
        with pytest.raises(QgsProcessingException, match=words):
            processing.run(f"rpcblock:{alg}", params, feedback=fb)
        left = set(os.listdir(tmp_path)) - before
        assert not left, (name, left)
    else:
        processing.run(f"rpcblock:{alg}", params, feedback=fb)
        assert any(words in m for m in fb.messages), (name, fb.messages)
        if name == "iteration limit":
            assert not os.path.exists(tmp_path / "rpc")
    err = capfd.readouterr()
    assert "Traceback" not in err.out + err.err, name


def _table(b, tmp, rows, header=("image_id", "e0", "e1", "e2", "f0", "f1", "f2")):
    return _write_csv(tmp / "params.csv", [list(header)] + [list(r) for r in rows])


def test_exportrpc_validates_its_table(provider, block, tmp_path, capfd):
    import processing
    from qgis.core import QgsProcessingException
    ids = [os.path.splitext(os.path.basename(p))[0] for p in block["images"]]
    good = [(i, 0.5, 0, 0, -0.3, 0, 0) for i in ids]
    out = str(tmp_path / "rpc")

    def run(table, **extra):
        return processing.run("rpcblock:exportrpc", dict(
            {"IMAGES": block["images"], "IMAGE_PARAMS": table, "OUTPUT_RPC_FOLDER": out},
            **extra))
    for rows, words in (([good[0], good[0]] + good[1:], "twice"),
                        ([], "holds no row"),
                        ([(ids[0], 1e9, 0, 0, 0, 0, 0)] + good[1:], "beyond any RPC bias"),
                        ([(ids[0], "nan", 0, 0, 0, 0, 0)] + good[1:], "not finite")):
        with pytest.raises(QgsProcessingException, match=words):
            run(_table(block, tmp_path, rows))
        assert not os.path.exists(out), words
    stale = _write_csv(tmp_path / "stale.csv", [["image_id", "e0", "e1", "e2", "f0", "f1", "f2",
                                                 "converged"]] +
                       [list(r) + [0] for r in good])
    with pytest.raises(QgsProcessingException, match="did not converge"):
        run(stale)
    assert run(stale, FORCE_OUTPUT=True)["N_IMAGES"] == len(ids)
    shutil.rmtree(out)
    fb = recording_feedback()
    processing.run("rpcblock:exportrpc", {"IMAGES": block["images"],
                                          "IMAGE_PARAMS": _table(block, tmp_path, good[:2]),
                                          "OUTPUT_RPC_FOLDER": out}, feedback=fb)
    assert any("have no row in the parameter table" in m for m in fb.messages)
    assert sorted(os.listdir(out)) == sorted(i + e for i in ids[:2] for e in (".vrt", "_RPC.TXT"))
    err = capfd.readouterr()
    assert "Traceback" not in err.out + err.err


def test_orthorectify_refuses_what_would_be_empty(provider, block, tmp_path, capfd):
    """A DEM beside the images: refused before anything is written; a
    target CRS given as a PROJ string is the one written."""
    import processing
    from osgeo import gdal, osr
    from qgis.core import QgsProcessingException
    from rpcblock.core.geometry.dem import write_geotiff
    far = str(tmp_path / "far.tif")
    write_geotiff(far, np.full((20, 20), 50.0), (0.0, 0.01, 0.0, 1.0, 0.0, -0.01))
    out = tmp_path / "ortho"
    with pytest.raises(QgsProcessingException, match="does not cover image"):
        processing.run("rpcblock:orthorectify", {"IMAGES": block["images"][:1], "DEM": far,
                                                 "DEM_VERTICAL": 0, "RESOLUTION": 50.0,
                                                 "OUTPUT_FOLDER": str(out)})
    assert not out.exists() or not os.listdir(out)
    proj = "+proj=utm +zone=50 +datum=WGS84 +units=m +no_defs +type=crs"
    from qgis.core import QgsProcessingContext, QgsProject
    ctx = QgsProcessingContext()
    ctx.setProject(QgsProject.instance())
    res = processing.run("rpcblock:orthorectify", {
        "IMAGES": block["images"][:1], "DEM": block["dem"], "DEM_VERTICAL": 0,
        "RESOLUTION": 50.0, "TARGET_CRS": proj, "OUTPUT_FOLDER": str(out)}, context=ctx)
    written = [n for n in os.listdir(out) if n.endswith(".tif")]
    assert res["N_IMAGES"] == 1 and len(written) == 1
    # The orthoimages are opened in the project when the run ends.
    assert sorted(ctx.layersToLoadOnCompletion()) == [str(out / written[0])]
    srs = osr.SpatialReference(wkt=gdal.Open(str(out / written[0])).GetProjection())
    assert srs.GetUTMZone() == 50
    err = capfd.readouterr()
    assert "Traceback" not in err.out + err.err


def test_a_diverged_run_writes_nothing_unless_forced(provider, block, tmp_path, monkeypatch):
    """The kernel's divergence status (rarely reached since the datum and
    the objective checks) ends the run with the cause and the remedy and no
    file; FORCE_OUTPUT writes the outputs, refined RPCs included."""
    from dataclasses import replace as dc_replace

    import processing
    import rpcblock.algorithms.geoposition as geo
    from qgis.core import QgsProcessingException
    from rpcblock.core.adjust.result import Status
    real = geo.planar_adjustment

    def diverging(*args, **kwargs):
        r = real(*args, **kwargs)
        return dc_replace(r, status=Status.DIVERGED, reason="diverging: the residuals grow")
    monkeypatch.setattr(geo, "planar_adjustment", diverging)
    params = _geo(block, tmp_path, METHOD=0, OUTPUT_RPC_FOLDER=str(tmp_path / "rpc"),
                  OUTPUT_REPORT=str(tmp_path / "r.html"))
    with pytest.raises(QgsProcessingException, match="diverged.*Remedy: the adaptive method"):
        processing.run("rpcblock:geoposition", params)
    assert os.listdir(tmp_path) == []
    res = processing.run("rpcblock:geoposition", dict(params, FORCE_OUTPUT=True))
    assert res["CONVERGED"] == 0 and len(os.listdir(tmp_path / "rpc")) == 2 * len(block["images"])


def test_a_fault_inside_becomes_a_message(provider, block, tmp_path, monkeypatch, capfd):
    """An unexpected exception (here a simulated fault of the ray tracing)
    reaches the user as a message naming the algorithm and the fault, not as
    a traceback; nothing is written."""
    import processing
    import rpcblock.algorithms.geoposition as geo
    from qgis.core import QgsProcessingException

    def broken(*args, **kwargs):
        raise ValueError("simulated fault")
    monkeypatch.setattr(geo, "initial_state", broken)
    with pytest.raises(QgsProcessingException,
                       match="Geo-position an image block failed: ValueError: simulated fault"):
        processing.run("rpcblock:geoposition", _geo(block, tmp_path))
    assert os.listdir(tmp_path) == []
    err = capfd.readouterr()
    assert "Traceback" not in err.out + err.err


@pytest.mark.parametrize("where", ["reading", "writing"])
def test_a_failed_run_leaves_no_layer_to_load(provider, block, tmp_path, monkeypatch, where):
    """Outputs with a destination project, as the dialog's "Open output file"
    boxes give them: a successful run has them loaded afterwards; a run that
    fails, in the intake or while writing its tables, has none, so the
    dialog shows the error alone and not "the following layers were not
    correctly generated" below it."""
    import processing
    import rpcblock.algorithms.adjustment_outputs as adjustment_outputs
    from qgis.core import (QgsProcessingContext, QgsProcessingException,
                           QgsProcessingOutputLayerDefinition, QgsProject)

    def opened(name):
        return QgsProcessingOutputLayerDefinition(str(tmp_path / name), QgsProject.instance())
    outputs = {"OUTPUT_POINTS": opened("points.gpkg"), "OUTPUT_IMAGES": opened("images.csv"),
               "OUTPUT_RESIDUALS": opened("residuals.csv")}
    good = QgsProcessingContext()
    processing.run("rpcblock:geoposition", dict(_geo(block, tmp_path), **outputs), context=good)
    assert len(good.layersToLoadOnCompletion()) == 3          # the baseline: all three
    for f in os.listdir(tmp_path):
        os.remove(tmp_path / f)
    params = dict(_geo(block, tmp_path), **outputs)
    if where == "reading":
        rows = _rows(block)
        col = rows[0].index("image_id")
        params["MEASUREMENTS"] = _write_csv(tmp_path.parent / f"{tmp_path.name}_m.csv", [rows[0]] + [
            [("NOT_AN_IMAGE" if k == col else v) for k, v in enumerate(r)] for r in rows[1:]])
    else:
        real = adjustment_outputs.table_sink

        def failing(alg, parameters, key, context, spec):
            if key == "OUTPUT_RESIDUALS":
                raise OSError("simulated: no space left on device")
            return real(alg, parameters, key, context, spec)
        monkeypatch.setattr(adjustment_outputs, "table_sink", failing)
    bad = QgsProcessingContext()
    # The dialog checks the parameters in the run's context first.
    alg = provider.algorithm("geoposition").create()
    assert alg.checkParameterValues(params, bad)[0]
    assert dict(bad.layersToLoadOnCompletion()) == {}
    still_open = []
    if where == "writing" and os.path.isdir("/proc/self/fd"):
        remove = os.remove

        def remove_closed(path):
            fds = os.listdir("/proc/self/fd")
            still_open.extend(path for fd in fds if _readlink(f"/proc/self/fd/{fd}") == path)
            remove(path)
        monkeypatch.setattr(os, "remove", remove_closed)
    with pytest.raises(QgsProcessingException):
        processing.run("rpcblock:geoposition", params, context=bad)
    monkeypatch.undo()
    assert dict(bad.layersToLoadOnCompletion()) == {}
    assert still_open == []             # the failed run's sinks were closed first
    # Nor is anything half-written left (the points and image tables were
    # complete when the residuals failed).
    assert os.listdir(tmp_path) == []
