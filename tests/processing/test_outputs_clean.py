"""Outputs that cannot be written and messages that name their fault (issue
29, items 6 and 7): a full or read-only disk is refused before any work or
ends in one message naming the path, with nothing of the run left; the
orthoimage's size is checked first; and the inputs that used to end in a
message about something else (0 pairs, a table without points, UTF-16,
a file for a folder, a colour DEM, NaN pixels, the simulator's overrides)
say what is wrong."""

import contextlib
import errno
import os
import subprocess

import numpy as np
import pytest
from helpers import recording_feedback


@pytest.fixture(scope="module")
def block(nadir_block):
    """The TH-1-like nadir block (4 images, SRTM-like DEM), the session's
    (the tests only read it)."""
    return nadir_block


def _geo(b, **outputs):
    p = {"IMAGES": b["images"], "MEASUREMENTS": b["measurements"], "GCPS": b["gcps"],
         "CHECKPOINTS": b["checkpoints"], "DEM": b["dem"], "DEM_VERTICAL": 0}
    p.update(outputs)
    return p


def _listing(folder):
    """Every path under ``folder``, relative."""
    return sorted(os.path.relpath(os.path.join(base, n), folder)
                  for base, dirs, files in os.walk(folder) for n in dirs + files)


@contextlib.contextmanager
def _tmpfs(path, size, read_only=False):
    """A tmpfs of ``size`` (mount's syntax, e.g. "64k") at ``path``;
    skips the test where mounting is not allowed."""
    os.makedirs(path, exist_ok=True)
    opts = f"size={size}" + (",ro" if read_only else "")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield path
    finally:
        _umount(path)


def _umount(path):
    """Unmount ``path``; while a file there is still open (a sink of the
    failed run that the cycle collector has not freed yet, another worker's
    scan), collect and retry for up to 5 s, then detach it lazily: the
    test's assertions were made on the listing before."""
    import gc
    import time
    for _ in range(50):
        if subprocess.run(["umount", str(path)], capture_output=True).returncode == 0:
            return
        gc.collect()
        time.sleep(0.1)
    subprocess.run(["umount", "-l", str(path)], check=True)


def _fill(folder, leave):
    """Fill the file system of ``folder`` up to ``leave`` bytes free."""
    free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
    with open(os.path.join(folder, "filler"), "wb") as f:
        with contextlib.suppress(OSError):
            f.write(b"\0" * max(free - leave, 0))
            f.flush()


# Item 6: outputs that cannot be written.

def test_a_full_disk_is_refused_before_any_work(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    disk = tmp_path / "disk"
    with _tmpfs(disk, "64k"):
        _fill(str(disk), 0)
        with pytest.raises(QgsProcessingException) as err:
            processing.run("rpcblock:geoposition", _geo(
                block, OUTPUT_POINTS=str(tmp_path / "p.gpkg"),
                OUTPUT_RPC_FOLDER=str(disk / "rpc")))
        assert f"the folder {disk} cannot be written: No space left on device" in str(err.value)
        assert _listing(disk) == ["filler"]
    assert not (tmp_path / "p.gpkg").exists()


def test_a_read_only_disk_is_refused_before_any_work(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    disk = tmp_path / "ro"
    with _tmpfs(disk, "64k", read_only=True):
        with pytest.raises(QgsProcessingException,
                           match=f"folder {disk} cannot be written: Read-only file system"):
            processing.run("rpcblock:geoposition", _geo(
                block, OUTPUT_POINTS=str(tmp_path / "p.gpkg"),
                OUTPUT_REPORT=str(disk / "report.html")))


def test_a_disk_that_fills_during_the_run_leaves_nothing(block, tmp_path):
    """Room for the check's probe, not for the refined RPCs: one message
    naming a refined RPC file and the cause; the RPC folder the run made
    and the adjusted points written before are removed."""
    import processing
    from qgis.core import QgsProcessingException
    disk = tmp_path / "disk"
    with _tmpfs(disk, "64k"):
        _fill(str(disk), 12 * 1024)
        with pytest.raises(QgsProcessingException) as err:
            processing.run("rpcblock:geoposition", _geo(
                block, OUTPUT_POINTS=str(tmp_path / "p.gpkg"),
                OUTPUT_RPC_FOLDER=str(disk / "rpc")))
        message = str(err.value)
        assert str(disk / "rpc") in message and "No space left on device" in message, message
        assert _listing(disk) == ["filler"]
    assert not (tmp_path / "p.gpkg").exists()


def test_a_disk_that_fills_during_a_geopackage_write_names_its_path(block, tmp_path):
    """Room for the check's probe, not for the adjusted points' GeoPackage:
    the message names the file, not the output's label, and says the disk
    is full; nothing is left."""
    import processing
    from qgis.core import QgsProcessingException
    disk = tmp_path / "disk"
    with _tmpfs(disk, "64k"):
        _fill(str(disk), 12 * 1024)
        with pytest.raises(QgsProcessingException) as err:
            processing.run("rpcblock:geoposition", _geo(
                block, OUTPUT_POINTS=str(disk / "points.gpkg")))
        message = str(err.value)
        assert str(disk / "points.gpkg") in message, message
        assert "No space left on device" in message and "Adjusted points" not in message, message
        assert _listing(disk) == ["filler"]


def test_matched_tie_points_on_a_full_disk_end_in_an_error_naming_the_file(provider, tmp_path):
    """rpcblock:matchtiepoints with its tie points' GeoPackage on a disk
    with room for the check's probe only: it ended well, with a GeoPackage
    of no row; now one message names the file and the full disk, and
    nothing of the run stays (the measurements' CSV, elsewhere, included)."""
    pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")
    import processing
    from helpers import shared
    from qgis.core import QgsProcessingException
    disk = tmp_path / "disk"
    out = tmp_path / "out"
    out.mkdir()
    with _tmpfs(disk, "64k"):
        _fill(str(disk), 12 * 1024)
        with pytest.raises(QgsProcessingException) as err:
            processing.run("rpcblock:matchtiepoints", {
                "IMAGES": [shared("s2p_pair", "img_01.tif"), shared("s2p_pair", "img_02.tif")],
                "DEM": shared("s2p_pair", "dsm.tif"), "POINTS_PER_PAIR": 100,
                "OUTPUT_MEASUREMENTS": str(out / "tie.csv"),
                "OUTPUT_TIE_POINTS": str(disk / "tie.gpkg")})
        message = str(err.value)
        assert f"Cannot write {disk / 'tie.gpkg'}: No space left on device" in message, message
        assert _listing(disk) == ["filler"]
    assert _listing(out) == []


def test_a_failed_report_takes_the_refined_rpcs_with_it(block, tmp_path, monkeypatch):
    """The report is written last; when it fails (here a full disk the OS
    names no file for), the refined RPCs and tables written before go."""
    import processing
    from qgis.core import QgsProcessingException
    from rpcblock.core.products import report

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(report, "write_report", full)
    out = tmp_path / "out"
    out.mkdir()
    (out / "kept.txt").write_text("the user's")
    with pytest.raises(QgsProcessingException) as err:
        processing.run("rpcblock:geoposition", _geo(
            block, OUTPUT_POINTS=str(out / "p.gpkg"), OUTPUT_IMAGES=str(out / "i.csv"),
            OUTPUT_RPC_FOLDER=str(out / "rpc"), OUTPUT_REPORT=str(out / "report.html")))
    assert f"Cannot write {out / 'report.html'}: No space left on device" in str(err.value)
    assert _listing(out) == ["kept.txt"]


def test_a_refined_rpc_folder_that_existed_keeps_only_its_own_files(block, tmp_path,
                                                                    monkeypatch):
    import processing
    from qgis.core import QgsProcessingException
    from rpcblock.core.products import report

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(report, "write_report", full)
    rpc = tmp_path / "rpc"
    (rpc / "old").mkdir(parents=True)
    (rpc / "old" / "notes.txt").write_text("kept")
    with pytest.raises(QgsProcessingException):
        processing.run("rpcblock:geoposition", _geo(
            block, OUTPUT_POINTS=str(tmp_path / "p.gpkg"), OUTPUT_RPC_FOLDER=str(rpc),
            OUTPUT_REPORT=str(tmp_path / "report.html")))
    assert _listing(rpc) == ["old", "old/notes.txt"]


def test_gdal_failing_to_create_the_refined_vrt_is_named(tmp_path, monkeypatch):
    from osgeo import gdal
    from rpcblock.core.errors import RpcError
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.export import write_vrt
    from helpers import shared
    source = shared("gdal_autotest", "gcore", "rpc.vrt")
    monkeypatch.setattr(gdal, "Translate", lambda *a, **k: None)
    target = str(tmp_path / "a.vrt")
    with pytest.raises(RpcError, match=f"could not write the refined VRT {target}"):
        write_vrt(target, read_rpc(source), source)
    assert os.listdir(tmp_path) == []


# Item 6: the orthoimage's size, checked before any work.

def _ortho(b, out, **extra):
    p = {"IMAGES": b["images"], "DEM": b["dem"], "DEM_VERTICAL": 0, "OUTPUT_FOLDER": str(out)}
    p.update(extra)
    return p


def test_the_orthoimage_size_is_what_gdal_writes(block, tmp_path):
    """The size told before the run (from the RPC footprint at the DEM's
    median height) against the GeoTIFF GDAL's warper writes: within 2 %
    (the footprint's edge at other heights and GDAL's half-pixel border)."""
    import processing
    from osgeo import gdal
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.accuracy import utm_epsg
    from rpcblock.core.products.ortho import ortho_size
    res = processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o",
                                                         RESOLUTION=60.0))
    assert res["N_IMAGES"] == 4
    rpc = read_rpc(block["images"][0])
    size = ortho_size(rpc, Dem.open(block["dem"]), 60.0, utm_epsg(rpc.lon_off, rpc.lat_off))
    name = os.path.splitext(os.path.basename(block["images"][0]))[0] + "_ortho.tif"
    ds = gdal.Open(str(tmp_path / "o" / name))
    assert abs(size.width - ds.RasterXSize) <= 0.02 * ds.RasterXSize, (size, ds.RasterXSize)
    assert abs(size.height - ds.RasterYSize) <= 0.02 * ds.RasterYSize, (size, ds.RasterYSize)


def test_a_huge_orthoimage_is_refused_before_any_work(block, tmp_path):
    """RESOLUTION=0.01 (centimetres for metres) on 5 m images: refused with
    the size it would have; MAX_PIXELS lifts the limit."""
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match=r"would have [\d,]+ x [\d,]+ = .*MAX_PIXELS"):
        processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o", RESOLUTION=0.01))
    assert not (tmp_path / "o").exists()
    with pytest.raises(QgsProcessingException, match="limit of 1e"):
        processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o", RESOLUTION=60.0,
                                                       MAX_PIXELS=1e4))
    res = processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o", RESOLUTION=60.0,
                                                         MAX_PIXELS=0))
    assert res["N_IMAGES"] == 4


def test_metres_given_for_a_geographic_crs_are_named(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="RESOLUTION 20 is in degrees"):
        processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o", RESOLUTION=20.0,
                                                       TARGET_CRS="EPSG:4326"))
    assert not (tmp_path / "o").exists()


# Item 7: messages that name the fault.

def test_no_pair_of_images_in_intersectionangles_is_named(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    one = tmp_path / "one_image.csv"
    rows = open(block["measurements"]).read().splitlines()
    first = os.path.splitext(os.path.basename(block["images"][0]))[0]
    one.write_text("\n".join([rows[0]] + [r for r in rows[1:] if r.split(",")[1] == first]))
    with pytest.raises(QgsProcessingException, match="No pair of images shares a measured point"):
        processing.run("rpcblock:intersectionangles", {
            "IMAGES": block["images"], "MEASUREMENTS": str(one),
            "OUTPUT": str(tmp_path / "angles.csv")})
    assert not (tmp_path / "angles.csv").exists()


def test_a_gcp_table_without_geometry_is_named(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    table = tmp_path / "gcps.csv"
    table.write_text("point_id,lon,lat,height\nG1,116.2,38.6,20.0\n")
    with pytest.raises(QgsProcessingException, match="is a table without geometry"):
        processing.run("rpcblock:geoposition", dict(
            _geo(block, OUTPUT_POINTS=str(tmp_path / "p.gpkg")), GCPS=str(table)))


def test_a_utf16_measurement_table_is_named(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    wide = tmp_path / "measurements.csv"
    wide.write_text(open(block["measurements"]).read(), encoding="utf-16")
    with pytest.raises(QgsProcessingException, match="is a UTF-16 text file"):
        processing.run("rpcblock:geoposition", dict(
            _geo(block, OUTPUT_POINTS=str(tmp_path / "p.gpkg")), MEASUREMENTS=str(wide)))


def test_a_file_given_as_the_refined_rpc_folder_is_named(block, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="is a file, not a folder"):
        processing.run("rpcblock:orthorectify", _ortho(block, tmp_path / "o", RESOLUTION=60.0,
                                                       RPC_FOLDER=block["measurements"]))


def test_a_colour_rendering_given_as_dem_is_named(block, tmp_path):
    import processing
    from osgeo import gdal
    from qgis.core import QgsProcessingException
    rgb = str(tmp_path / "rendered.tif")
    src = gdal.Open(block["dem"])
    out = gdal.GetDriverByName("GTiff").Create(rgb, src.RasterXSize, src.RasterYSize, 3,
                                               gdal.GDT_Byte)
    out.SetGeoTransform(src.GetGeoTransform())
    out.SetProjection(src.GetProjection())
    for k in range(3):
        out.GetRasterBand(k + 1).Fill(100 + 20 * k)
    out = None
    with pytest.raises(QgsProcessingException, match="it holds colours, not heights"):
        processing.run("rpcblock:orthorectify", dict(_ortho(block, tmp_path / "o",
                                                            RESOLUTION=60.0), DEM=rgb))


def _imported(res):
    from qgis.core import QgsVectorLayer
    return [(f["point_id"], f["image_id"], float(f["sample"]), float(f["line"]))
            for f in QgsVectorLayer(res["OUTPUT"]).getFeatures()]


def test_imported_matches_with_nan_pixels_are_left_out_by_name(provider, tmp_path):
    import processing
    pairs = tmp_path / "a__b.txt"
    pairs.write_text("10 20 11 21\nnan 30 12 31\n40 inf 41 42\n50 60 51 61\n")
    feedback = recording_feedback()
    res = processing.run("rpcblock:importmeasurements", {
        "FORMAT": 2, "FILES": [str(pairs)], "OUTPUT": str(tmp_path / "m.csv")},
        feedback=feedback)
    assert res["N_MEASUREMENTS"] == 4 and res["N_POINTS"] == 2
    rows = _imported(res)
    assert len(rows) == 4 and all(np.isfinite(r[2:]).all() for r in rows)
    assert any("2 of its 4 matches have pixel coordinates that are not finite" in w
               for w in feedback.warnings), feedback.warnings


def test_imported_points_with_nan_pixels_or_no_id_are_left_out_by_name(provider, tmp_path):
    import processing
    for image, body in (("a", "Pt.x,Pt.y,Id\n1,2,P1\nnan,3,P2\n4,5,\n6,7,P3\n"),
                        ("b", "Pt.x,Pt.y,Id\n1,2,P1\n3,inf,P2\n6,7,P3\n")):
        (tmp_path / f"{image}.tif.csv").write_text(body)
    feedback = recording_feedback()
    res = processing.run("rpcblock:importmeasurements", {
        "FORMAT": 0, "FILES": [str(tmp_path / "a.tif.csv"), str(tmp_path / "b.tif.csv")],
        "OUTPUT": str(tmp_path / "m.csv")}, feedback=feedback)
    rows = _imported(res)
    assert sorted((r[0], r[1]) for r in rows) == [("P1", "a"), ("P1", "b"), ("P3", "a"),
                                                   ("P3", "b")]
    assert res["N_MEASUREMENTS"] == 4 and res["N_POINTS"] == 2
    assert any("1 measurement(s) with an empty point or image id" in w
               for w in feedback.warnings), feedback.warnings
    assert any("2 measurement(s) with pixel coordinates that are not finite" in w and
               "'P2' in 'a'" in w for w in feedback.warnings), feedback.warnings


def test_simulator_overrides_of_passes_and_cameras_work(provider, tmp_path):
    import processing
    res = processing.run("rpcblock:simulateblock", {
        "PRESET": 0, "DEMS": [], "OUTPUT_FOLDER": str(tmp_path / "sim"),
        "OVERRIDES": '{"passes": [{"name": "A", "cross_offset": -9000}, {"name": "B", '
                     '"cross_offset": 9000, "look_offset": 500}], "cameras": [{"name": "N", '
                     '"tilt": 0, "gsd": 5, "width": 3000}, {"name": "F", "tilt": 20, '
                     '"gsd": 5, "width": 3000}]}'})
    # 2 passes x 2 cameras x 2 scenes (the preset's n_scenes).
    assert res["N_IMAGES"] == 8
    names = sorted(os.listdir(tmp_path / "sim" / "images"))
    assert names[0].startswith("A_") and any("_F" in n for n in names), names


@pytest.mark.parametrize("overrides,named", [
    ('{"passes": [{"name": "P1", "offset": 3}]}', r"passes\[0\]: unknown field\(s\) offset"),
    ('{"cameras": [{"name": "N", "tilt": 0, "gsd": 5}]}', r"cameras\[0\]: width missing"),
    ('{"passes": [{"name": "P1"}, {"name": "P1"}]}', "P1 are given twice"),
    ('{"n_tp": "many"}', "n_tp must be a whole number"),
    ('{"passes": {"name": "P1"}}', "passes must be a non-empty list of objects"),
    ('[1, 2]', "must be a JSON object")])
def test_simulator_overrides_that_cannot_be_used_are_named(provider, tmp_path, overrides,
                                                           named):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match=named):
        processing.run("rpcblock:simulateblock", {"PRESET": 0, "DEMS": [],
                                                  "OVERRIDES": overrides,
                                                  "OUTPUT_FOLDER": str(tmp_path / "x")})
    assert not (tmp_path / "x").exists()


def test_the_shipped_model_without_the_image_table_says_so(block, tmp_path):
    """The model's refined-RPC step reads the image parameters of its
    adjustment step: left unwritten, it is named (was an AttributeError)."""
    import processing
    from qgis.core import QgsProcessingException
    feedback = recording_feedback()
    with pytest.raises(QgsProcessingException):
        processing.run("rpcblock:rpcblock_workflow", {
            "IMAGES": block["images"], "MEASUREMENTS": block["measurements"],
            "GCPS": block["gcps"], "CHECKPOINTS": block["checkpoints"], "DEM": block["dem"],
            "DEM_VERTICAL": 0, "DEM_SIGMA": 4.5, "METHOD": 1, "RESOLUTION": 60,
            "geoposition:ADJUSTED_POINTS": str(tmp_path / "p.gpkg"),
            "exportrpc:REFINED_RPC_FOLDER": str(tmp_path / "rpc"),
            "orthorectify:ORTHOIMAGE_FOLDER": str(tmp_path / "ortho")}, feedback=feedback)
    assert any("No image parameter table (IMAGE_PARAMS)" in e for e in feedback.errors), \
        feedback.errors
