"""End to end through qgis_process.bin, from fresh profiles: the development
link the README describes, and the packaged zip."""

import os
import subprocess
import sys
import zipfile

import pytest
from helpers import ROOT
from helpers import fresh_profile as _fresh_profile
from helpers import qgis_process_json


def test_raytrace_from_a_fresh_profile(tmp_path, small_block_cli):
    profile = _fresh_profile(tmp_path, ROOT)
    out = str(tmp_path / "points.gpkg")
    args = ["run", "rpcblock:raytrace", "--"]
    args += [f"IMAGES={p}" for p in small_block_cli["images"]]
    args += [f"MEASUREMENTS={small_block_cli['measurements']}", f"DEM={small_block_cli['dem']}",
             "DEM_VERTICAL=0", f"OUTPUT={out}"]
    res = qgis_process_json(profile, *args)
    assert res["results"]["N_POINTS"] == 25
    assert res["results"]["N_FAILED"] == 0
    assert os.path.exists(out)


def test_packaged_zip_installs_and_loads(tmp_path, small_block_cli):
    zpath = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "package.py"),
                            "--output", str(tmp_path / "dist")], capture_output=True, text=True,
                           check=True).stdout.strip()
    names = zipfile.ZipFile(zpath).namelist()
    assert "rpcblock/metadata.txt" in names and "rpcblock/core/geometry/rpc.py" in names
    assert "rpcblock/models/rpcblock_workflow.model3" in names
    assert "rpcblock/styles/adjusted_points.qml" in names
    assert "rpcblock/help/geoposition.html" in names         # the dialogs' Help button
    assert "rpcblock/models/rpcblock_matched_workflow.model3" in names
    assert "rpcblock/docs/method.md" in names                # the README's links work installed
    assert not any(n.startswith(("rpcblock/tests", "rpcblock/bench", "rpcblock/.ci",
                                 "rpcblock/scripts", "rpcblock/.venv")) for n in names)
    assert not any("__pycache__" in n for n in names)
    unpacked = tmp_path / "unpacked"
    zipfile.ZipFile(zpath).extractall(unpacked)
    profile = _fresh_profile(tmp_path, unpacked / "rpcblock", copy=True)
    listing = qgis_process_json(profile, "list")
    algs = listing["providers"]["rpcblock"]["algorithms"]
    assert "rpcblock:raytrace" in algs and "rpcblock:rpcblock_workflow" in algs
    # The models' outputs are there, so their child algorithms were found.
    help_model = qgis_process_json(profile, "help", "rpcblock:rpcblock_workflow")
    assert "geoposition:ADJUSTED_POINTS" in help_model["outputs"], help_model["outputs"].keys()
    out = str(tmp_path / "zip_points.gpkg")
    res = qgis_process_json(profile, "run", "rpcblock:raytrace", "--",
                            *[f"IMAGES={p}" for p in small_block_cli["images"]],
                            f"MEASUREMENTS={small_block_cli['measurements']}",
                            f"DEM={small_block_cli['dem']}", f"OUTPUT={out}")
    assert res["results"]["N_POINTS"] == 25


@pytest.fixture(scope="module")
def small_block_cli(tmp_path_factory):
    from helpers import make_small_block
    return make_small_block(str(tmp_path_factory.mktemp("cli_block")))


def test_main_job_through_qgis_process(tmp_path):
    """The README's main job: simulate the TH-1-like weak block, then
    rpcblock:geoposition with its default method (adaptive); every
    documented result is in the JSON, and the check points are at least as
    good as the planar adjustment's on the same block (METHOD 0, the
    adaptive method's weak-geometry limit)."""
    profile = _fresh_profile(tmp_path, ROOT)
    # The height unit and datum options are documented under these names.
    described = qgis_process_json(profile, "help", "rpcblock:geoposition")["parameters"]
    for key in ("GCP_VERTICAL", "GCP_HEIGHT_UNIT", "DEM_HEIGHT_UNIT", "DEM_VERTICAL"):
        assert key in described, key
    block = tmp_path / "block"
    sim = _simulate(profile, block)
    assert sim["results"]["N_IMAGES"] == 4
    images = sorted((block / "images").iterdir())
    res = _geoposition(profile, block, images, tmp_path)
    for key in ("RMS_X", "RMS_Y", "RMS_PLANE", "RMS_Z", "N_CHECK", "ITERATIONS", "CONVERGED",
                "RMS_PX", "SIGMA_PX", "SIGMA_DEM_M"):
        assert key in res, key
    assert res["N_CHECK"] == 18 and res["CONVERGED"] == 1
    (tmp_path / "planar").mkdir()
    planar = _geoposition(profile, block, images, tmp_path / "planar", "METHOD=0")
    assert res["RMS_PLANE"] <= planar["RMS_PLANE"] and res["RMS_Z"] <= planar["RMS_Z"]
    # ... and well below no adjustment (vendor RPCs: 4.83 m plane, 4.33 m
    # height; the adaptive run gives 2.97 and 3.63 m).
    from helpers import unadjusted_check_accuracy
    none = unadjusted_check_accuracy(str(block))
    assert res["RMS_PLANE"] < 0.75 * none.rms_plane and res["RMS_Z"] < 0.9 * none.rms_z, \
        (none.rms_plane, none.rms_z)
    assert res["RMS_PX"] < 1.0
    assert (tmp_path / "i.csv").exists() and (tmp_path / "r.csv").exists()

    # Determinism: a second simulation and a second adjustment, in fresh
    # processes, write the same files.
    block2 = tmp_path / "block2"
    _simulate(profile, block2)
    for rel in ["measurements.csv", "dems/srtm_like.tif"] + [f"images/{p.name}" for p in images]:
        assert (block / rel).read_bytes() == (block2 / rel).read_bytes(), rel
    assert _features(block / "gcps.gpkg") == _features(block2 / "gcps.gpkg")
    out2 = tmp_path / "again"
    out2.mkdir()
    res2 = _geoposition(profile, block, images, out2)
    assert {k: v for k, v in res.items() if not k.startswith("OUTPUT")} == \
        {k: v for k, v in res2.items() if not k.startswith("OUTPUT")}
    for name in ("i.csv", "r.csv"):
        assert (tmp_path / name).read_bytes() == (out2 / name).read_bytes(), name
    assert _features(tmp_path / "p.gpkg") == _features(out2 / "p.gpkg")


def _simulate(profile, folder):
    """rpcblock:simulateblock as the README's main job runs it (TH-1-like,
    nadir images, SRTM-like DEM)."""
    return qgis_process_json(profile, "run", "rpcblock:simulateblock", "--", "PRESET=0",
                             "CAMERAS=1", "DEMS=1", f"OUTPUT_FOLDER={folder}")


def _geoposition(profile, block, images, out, *extra):
    """rpcblock:geoposition (default method unless ``extra`` says otherwise)
    on a simulated block, as the README's main job runs it; outputs p.gpkg,
    i.csv, r.csv in ``out``; returns the results."""
    return qgis_process_json(
        profile, "run", "rpcblock:geoposition", "--", *[f"IMAGES={p}" for p in images],
        f"MEASUREMENTS={block / 'measurements.csv'}", f"GCPS={block / 'gcps.gpkg'}",
        f"CHECKPOINTS={block / 'checkpoints.gpkg'}", f"DEM={block / 'dems' / 'srtm_like.tif'}",
        "DEM_VERTICAL=0", "DEM_SIGMA=5", *extra, f"OUTPUT_POINTS={out / 'p.gpkg'}",
        f"OUTPUT_IMAGES={out / 'i.csv'}", f"OUTPUT_RESIDUALS={out / 'r.csv'}")["results"]


def _features(path):
    """Every attribute and coordinate of a vector file at full precision
    (GeoPackages also hold a write time, so their bytes differ)."""
    from osgeo import ogr
    ds = ogr.Open(str(path))
    lyr = ds.GetLayer(0)
    rows = []
    for f in lyr:
        g = f.GetGeometryRef()
        rows.append((tuple(f.GetField(i) for i in range(f.GetFieldCount())),
                     g.ExportToIsoWkb() if g is not None else None))
    return rows


@pytest.mark.slow
def test_shipped_model_runs_headless(tmp_path):
    """models/rpcblock_workflow.model3 through `qgis_process.bin run <model file>`:
    geoposition -> exportrpc -> orthorectify on a simulated block."""
    profile = _fresh_profile(tmp_path, ROOT)
    block = tmp_path / "block"
    qgis_process_json(profile, "run", "rpcblock:simulateblock", "--", "PRESET=0", "CAMERAS=1",
                      "DEMS=1", f"OUTPUT_FOLDER={block}")
    images = sorted((block / "images").iterdir())
    out = tmp_path / "out"
    out.mkdir()
    res = qgis_process_json(
        profile, "run", os.path.join(ROOT, "models", "rpcblock_workflow.model3"), "--",
        *[f"IMAGES={p}" for p in images], f"MEASUREMENTS={block / 'measurements.csv'}",
        f"GCPS={block / 'gcps.gpkg'}", f"CHECKPOINTS={block / 'checkpoints.gpkg'}",
        f"DEM={block / 'dems' / 'srtm_like.tif'}", "DEM_VERTICAL=0", "DEM_SIGMA=4.5", "METHOD=1",
        "RESOLUTION=40", f"geoposition:ADJUSTED_POINTS={out / 'points.gpkg'}",
        f"geoposition:IMAGE_PARAMETERS={out / 'images.csv'}",
        f"geoposition:RESIDUALS={out / 'residuals.csv'}",
        f"geoposition:REPORT={out / 'report.html'}", f"exportrpc:REFINED_RPC_FOLDER={out / 'rpc'}",
        f"orthorectify:ORTHOIMAGE_FOLDER={out / 'ortho'}")["results"]
    assert res["orthorectify:ORTHOIMAGE_FOLDER"] == str(out / "ortho")
    assert len(list((out / "ortho").glob("*_ortho.tif"))) == 4
    assert len(list((out / "rpc").glob("*.vrt"))) == 4
    assert (out / "report.html").exists()
    listing = qgis_process_json(profile, "list")
    assert "rpcblock:rpcblock_workflow" in listing["providers"]["rpcblock"]["algorithms"]
