"""rpcblock:referencegcps through qgis_process on references that cannot be
used (issue 31's bad input): one that does not overlap the images, one
without a CRS and one of nodata only end with an error naming the file and
the fault and leave no output; one with too little texture over most of
each image's cells ends with GCPs and a warning that counts the cells
without a match, as the per-image log lines do. The references are made
here from the simulator's reference orthoimage of a small rendered block."""

import json
import re

import numpy as np
import pytest
from helpers import ROOT, fresh_profile, qgis_process_run, reference_block

pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("refbad")
    block = reference_block(str(root / "b"), factors=(1.0,))
    return {"profile": fresh_profile(root, ROOT), "block": block, "root": root}


def _reference(case, name, edit):
    """A copy of the block's reference, ``edit(ds)`` applied, in the
    module's folder."""
    from osgeo import gdal
    gdal.UseExceptions()
    path = str(case["root"] / name)
    ds = gdal.GetDriverByName("GTiff").CreateCopy(path, gdal.Open(case["block"]["references"][1.0]))
    edit(ds)
    ds = None
    return path


def _run(case, reference, out):
    b = case["block"]
    out.mkdir()
    p = qgis_process_run(case["profile"], "run", "rpcblock:referencegcps", "--",
                         *[f"IMAGES={i}" for i in sorted(b["paths"]["images"].values())],
                         f"REFERENCE={reference}", f"DEM={b['dem_path']}", "DEM_VERTICAL=0",
                         "POINTS_PER_IMAGE=64", f"OUTPUT_GCPS={out / 'g.gpkg'}",
                         f"OUTPUT_MEASUREMENTS={out / 'm.csv'}")
    return p.returncode, p.stderr, json.loads(p.stdout) if p.returncode == 0 else None


def _move(ds):
    gt = list(ds.GetGeoTransform())
    gt[0] += 100_000.0
    ds.SetGeoTransform(gt)


def _blank(ds):
    band = ds.GetRasterBand(1)
    band.SetNoDataValue(0)
    band.Fill(0)


@pytest.mark.parametrize("name, edit, message", [
    ("far.tif", _move, r"far\.tif \(lon .* lat .*\) overlaps none of the images P1_S01_NAD, "
                       r"P1_S02_NAD: choose a reference that covers them"),
    ("nocrs.tif", lambda ds: ds.SetProjection(""), r"nocrs\.tif has no CRS or no geotransform"),
    ("nodata.tif", _blank, r"nodata\.tif holds only nodata \(band 1\)"),
])
def test_a_reference_that_cannot_be_used_is_a_clear_error(case, tmp_path, name, edit, message):
    rc, stderr, _ = _run(case, _reference(case, name, edit), tmp_path / "out")
    assert rc == 1 and re.search(message, stderr), stderr[-1500:]
    assert "Traceback" not in stderr
    assert list((tmp_path / "out").iterdir()) == []


def test_a_reference_with_too_little_texture_is_warned_about_with_the_counts(case, tmp_path):
    """The reference flat over its western 60 %: in both images most cells
    find no match, which the warning counts (the same counts as each
    image's log line); the textured rest gives GCPs."""
    def flatten(ds):
        band = ds.GetRasterBand(1)
        a = band.ReadAsArray()
        a[:, : int(0.6 * a.shape[1])] = int(np.median(a))
        band.WriteArray(a)
    rc, stderr, out = _run(case, _reference(case, "flat.tif", flatten), tmp_path / "out")
    assert rc == 0, stderr[-1500:]
    info = " ".join(out["log"]["info"])
    warnings = " ".join(out["log"].get("warning", []))
    logged = dict((i, (int(c) - int(n), int(m))) for i, c, n, m in re.findall(
        r"(P1_S0\d_NAD): GSD [\d.]+ m, matched at [\d.]+ m; (\d+) cells, (\d+) on reference "
        r"nodata, (\d+) without a match", info))
    assert set(logged) == {"P1_S01_NAD", "P1_S02_NAD"}, info[-1500:]
    warning = re.search(r"too little texture .* cells without a match (.*)\.", warnings)
    assert warning, (warnings, info)
    warned = {i: (int(t), int(m)) for i, m, t in re.findall(r"(P1_S0\d_NAD) \((\d+) of (\d+)\)",
                                                           warning.group(1))}
    assert warned == logged
    assert all(m > 0.5 * t for t, m in warned.values())
    assert out["results"]["N_GCPS"] >= 6
