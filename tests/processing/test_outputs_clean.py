"""Outputs that cannot be written (issue 29, item 6): a full or read-only
disk is refused before any work or ends in one message naming the path,
with nothing of the run left; the orthoimage's size is checked first."""

import contextlib
import errno
import os
import subprocess

import numpy as np
import pytest


@pytest.fixture(scope="module")
def block(provider, tmp_path_factory):
    """The TH-1-like nadir block (4 images, SRTM-like DEM)."""
    import processing
    folder = str(tmp_path_factory.mktemp("clean") / "th1")
    processing.run("rpcblock:simulateblock", {"PRESET": 0, "CAMERAS": [1], "DEMS": [1],
                                              "OUTPUT_FOLDER": folder})
    images = sorted(os.path.join(folder, "images", n)
                    for n in os.listdir(os.path.join(folder, "images")))
    return {"folder": folder, "images": images,
            "measurements": os.path.join(folder, "measurements.csv"),
            "gcps": os.path.join(folder, "gcps.gpkg"),
            "checkpoints": os.path.join(folder, "checkpoints.gpkg"),
            "dem": os.path.join(folder, "dems", "srtm_like.tif")}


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
        subprocess.run(["umount", str(path)], check=True)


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
