"""The main job through qgis_process on a read-only copy of its inputs
(issue 29, items 8 and 9): geoposition, exportrpc, orthorectify and
matchtiepoints, each shipped model (whose inputs are QGIS's own raster
parameters), run as the provider registers it and by its file's path, and
a run refused by its checks, leave every input file's
bytes and every input folder's listing as they were (no ``.aux.xml``
statistics, no VRT rewritten), and no run's stderr carries pyproj's "Valid
PROJ data directory not found" when PROJ_DATA and PROJ_LIB are not set."""

import hashlib
import json
import os
import shutil
import stat

import pytest
from helpers import ROOT, fresh_profile, qgis_process_json, qgis_process_run, shared

#: The variables that would hand pyproj its data folder from outside.
PROJ_VARIABLES = ("PROJ_DATA", "PROJ_LIB")
PYPROJ_WARNING = "PROJ data directory not found"


def _snapshot(folder):
    """{path relative to ``folder``: sha256 of its bytes, or "dir"}."""
    out = {}
    for base, dirs, files in os.walk(folder):
        for name in dirs:
            out[os.path.relpath(os.path.join(base, name), folder)] = "dir"
        for name in files:
            path = os.path.join(base, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, folder)] = hashlib.sha256(f.read()).hexdigest()
    return out


def _set_read_only(folder, read_only):
    """Files r--, folders r-x (or back to writable). Root writes through
    such modes: the snapshot comparison is what the test asserts."""
    for base, dirs, files in os.walk(folder):
        for name in files:
            os.chmod(os.path.join(base, name), 0o444 if read_only else 0o644)
        os.chmod(base, 0o555 if read_only else 0o755)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A simulated block (TH-1-like, nadir images, SRTM-like DEM, also as a
    VRT over the GeoTIFF) and the real Ventoux crops with their SRTM tile,
    in one read-only folder."""
    root = tmp_path_factory.mktemp("untouched")
    profile = fresh_profile(root, ROOT)
    data = root / "inputs"
    qgis_process_json(profile, "run", "rpcblock:simulateblock", "--", "PRESET=0", "CAMERAS=1",
                      "DEMS=1", f"OUTPUT_FOLDER={data / 'block'}")
    from osgeo import gdal
    gdal.UseExceptions()
    gdal.Translate(str(data / "block" / "dems" / "srtm_like.vrt"),
                   str(data / "block" / "dems" / "srtm_like.tif"), format="VRT")
    ventoux = data / "ventoux"
    ventoux.mkdir()
    for name in ("left_image.tif", "left_image.geom", "right_image.tif", "right_image.geom"):
        shutil.copy(shared("shareloc", "phr_ventoux_2013", name), ventoux / name)
    shutil.copy(shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt"), ventoux / "N44E005.hgt")
    gdal.Translate(str(ventoux / "N44E005.vrt"), str(ventoux / "N44E005.hgt"), format="VRT")
    _set_read_only(data, True)
    yield {"profile": profile, "data": data}
    _set_read_only(data, False)


def _run(inputs, alg, *args):
    """qgis_process run of ``alg`` without PROJ_DATA and PROJ_LIB: (return
    code, stderr, results)."""
    out = qgis_process_run(inputs["profile"], "run", alg, "--", *args, unset=PROJ_VARIABLES)
    results = json.loads(out.stdout)["results"] if out.returncode == 0 else None
    return out.returncode, out.stderr, results


def _model(inputs, model, out, *args):
    """_run of the shipped model ``model`` with its adjusted points, image
    parameters, refined RPCs and orthoimages written into ``out``; the
    model run as the provider registers it (``rpcblock:<model>``), or by its
    file's path as a script would (``model`` a path ending in .model3)."""
    alg = model if model.endswith(".model3") else f"rpcblock:{model}"
    out.mkdir(parents=True, exist_ok=True)
    return _run(inputs, alg, *args,
                f"geoposition:ADJUSTED_POINTS={out / 'p.gpkg'}",
                f"geoposition:IMAGE_PARAMETERS={out / 'i.csv'}",
                f"exportrpc:REFINED_RPC_FOLDER={out / 'rpc'}",
                f"orthorectify:ORTHOIMAGE_FOLDER={out / 'ortho'}")


def _both_ways(model):
    """The shipped model ``model`` by its provider id and by its file's path
    (QGIS reads the file itself then: the provider's declarations of its
    raster inputs are not used)."""
    return [model, os.path.join(ROOT, "models", model + ".model3")]


def _check_untouched(runs, before, data):
    """Every run ended as expected (only "refused" with rc 1), without
    pyproj's warning, and the input folder is as it was (``before``)."""
    for name, (rc, stderr, _) in runs.items():
        assert (rc == 1) == (name == "refused"), (name, stderr[-2000:])
        assert PYPROJ_WARNING not in stderr, (name, stderr[-2000:])
    after = _snapshot(data)
    assert sorted(set(after) - set(before)) == [], "files appeared beside the inputs"
    assert sorted(k for k in before if after.get(k) != before[k]) == [], "input files changed"
    assert not os.stat(data).st_mode & stat.S_IWUSR


def _geoposition(inputs, out, *extra):
    block = inputs["data"] / "block"
    return _run(inputs, "rpcblock:geoposition", *_images(inputs),
                f"MEASUREMENTS={block / 'measurements.csv'}", f"GCPS={block / 'gcps.gpkg'}",
                f"CHECKPOINTS={block / 'checkpoints.gpkg'}",
                f"DEM={block / 'dems' / 'srtm_like.vrt'}", "DEM_VERTICAL=0", *extra)


def _images(inputs):
    return [f"IMAGES={p}" for p in sorted((inputs["data"] / "block" / "images").iterdir())]


def test_geoposition_leaves_its_inputs_as_they_were(inputs, tmp_path):
    """The adjustment with every output, and a run its checks refuse (the
    refined RPCs would land beside the images)."""
    data = inputs["data"]
    before = _snapshot(data)
    assert "block/dems/srtm_like.vrt" in before and "block/images/P1_S01_NAD.vrt" in before
    runs = {"geoposition": _geoposition(
        inputs, tmp_path, f"OUTPUT_POINTS={tmp_path / 'p.gpkg'}",
        f"OUTPUT_IMAGES={tmp_path / 'i.csv'}", f"OUTPUT_RESIDUALS={tmp_path / 'r.csv'}",
        f"OUTPUT_REPORT={tmp_path / 'report.html'}", f"OUTPUT_RPC_FOLDER={tmp_path / 'rpc'}")}
    runs["refused"] = _geoposition(inputs, tmp_path, f"OUTPUT_POINTS={tmp_path / 'p2.gpkg'}",
                                   f"OUTPUT_RPC_FOLDER={data / 'block' / 'images'}")
    _check_untouched(runs, before, data)
    assert runs["geoposition"][2]["CONVERGED"] == 1 and runs["geoposition"][2]["N_CHECK"] == 18


def test_the_main_model_leaves_its_inputs_as_they_were(inputs, tmp_path):
    """rpcblock:rpcblock_workflow with a VRT DEM: a model makes a layer of
    each raster input (to check it, to log it, to offer its extent to the
    steps), which wrote srtm_like.tif.aux.xml and rewrote srtm_like.vrt
    with its statistics before."""
    data = inputs["data"]
    block = data / "block"
    before = _snapshot(data)
    runs = {model: _model(
        inputs, model, tmp_path / str(k), *_images(inputs),
        f"MEASUREMENTS={block / 'measurements.csv'}", f"GCPS={block / 'gcps.gpkg'}",
        f"CHECKPOINTS={block / 'checkpoints.gpkg'}", f"DEM={block / 'dems' / 'srtm_like.vrt'}",
        "DEM_VERTICAL=0", "RESOLUTION=60")
        for k, model in enumerate(_both_ways("rpcblock_workflow"))}
    _check_untouched(runs, before, data)
    for k in range(2):
        assert len(list((tmp_path / str(k) / "ortho").glob("*_ortho.tif"))) == 4


@pytest.mark.slow
def test_the_matched_model_leaves_its_inputs_as_they_were(inputs, tmp_path):
    """rpcblock:rpcblock_matched_workflow on the Ventoux crops with a VRT
    over their SRTM tile (N44E005.hgt.aux.xml appeared before); its merge
    step is QGIS's own algorithm."""
    data = inputs["data"]
    ventoux = data / "ventoux"
    before = _snapshot(data)
    runs = {model: _model(
        inputs, model, tmp_path / str(k), f"IMAGES={ventoux / 'left_image.tif'}",
        f"IMAGES={ventoux / 'right_image.tif'}", f"DEM={ventoux / 'N44E005.vrt'}",
        "DEM_VERTICAL=1", "POINTS_PER_PAIR=40", "RESOLUTION=10")
        for k, model in enumerate(_both_ways("rpcblock_matched_workflow"))}
    _check_untouched(runs, before, data)
    for k in range(2):
        assert len(list((tmp_path / str(k) / "ortho").glob("*_ortho.tif"))) == 2


@pytest.mark.slow
def test_exportrpc_orthorectify_matchtiepoints_leave_their_inputs_as_they_were(inputs,
                                                                                tmp_path):
    data = inputs["data"]
    block, ventoux = data / "block", data / "ventoux"
    before = _snapshot(data)
    assert "ventoux/N44E005.hgt" in before
    runs = {"geoposition": _geoposition(inputs, tmp_path, f"OUTPUT_POINTS={tmp_path / 'p.gpkg'}",
                                        f"OUTPUT_IMAGES={tmp_path / 'i.csv'}")}
    runs["exportrpc"] = _run(inputs, "rpcblock:exportrpc", *_images(inputs),
                             f"IMAGE_PARAMS={tmp_path / 'i.csv'}",
                             f"OUTPUT_RPC_FOLDER={tmp_path / 'rpc'}")
    runs["orthorectify"] = _run(inputs, "rpcblock:orthorectify", *_images(inputs),
                                f"DEM={block / 'dems' / 'srtm_like.tif'}", "DEM_VERTICAL=0",
                                f"RPC_FOLDER={tmp_path / 'rpc'}", "RESOLUTION=60",
                                f"OUTPUT_FOLDER={tmp_path / 'ortho'}")
    runs["matchtiepoints"] = _run(
        inputs, "rpcblock:matchtiepoints", f"IMAGES={ventoux / 'left_image.tif'}",
        f"IMAGES={ventoux / 'right_image.tif'}", f"DEM={ventoux / 'N44E005.hgt'}",
        "POINTS_PER_PAIR=40", f"OUTPUT_MEASUREMENTS={tmp_path / 'tie.csv'}")
    _check_untouched(runs, before, data)
    assert runs["exportrpc"][2]["N_IMAGES"] == 4 and runs["orthorectify"][2]["N_IMAGES"] == 4
    assert runs["matchtiepoints"][2]["N_POINTS"] >= 10


@pytest.mark.slow
def test_referencegcps_leaves_its_inputs_as_they_were(inputs, tmp_path):
    """Ground control from a reference orthoimage (made here from the left
    Ventoux crop) for the right crop, and the reference model on the pair:
    the reference, the images and the SRTM tile given by path stay as they
    were."""
    from osgeo import gdal
    from rpcblock.core.geometry.dem import VerticalReference
    from rpcblock.core.geometry.rpcformats import (crop_offset, read_rpc_file,
                                                   shift_image_origin, write_rpc_vrt)
    from rpcblock.core.products.ortho import orthorectify
    data = tmp_path / "inputs"
    data.mkdir()
    for name in ("left_image.tif", "left_image.geom", "right_image.tif", "right_image.geom"):
        shutil.copy(shared("shareloc", "phr_ventoux_2013", name), data / name)
    shutil.copy(shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt"), data / "N44E005.hgt")
    left = shared("shareloc", "phr_ventoux_2013", "left_image.tif")
    md = shift_image_origin(read_rpc_file(shared("shareloc", "phr_ventoux_2013",
                                                 "left_image.geom")).metadata,
                            *crop_offset(gdal.Open(left)))
    vrt = write_rpc_vrt(str(tmp_path / "left.vrt"), md, None, None, pixels=left)
    orthorectify(vrt, str(data / "N44E005.hgt"), str(data / "reference.tif"), 1.0, 32631,
                 VerticalReference.AUTO)
    gdal.Translate(str(data / "N44E005.vrt"), str(data / "N44E005.hgt"), format="VRT")
    for aux in data.glob("*.aux.xml"):
        aux.unlink()       # the reference's making is not what is tested
    _set_read_only(data, True)
    try:
        before = _snapshot(data)
        runs = {"referencegcps": _run(
            inputs, "rpcblock:referencegcps", f"IMAGES={data / 'right_image.tif'}",
            f"REFERENCE={data / 'reference.tif'}", f"DEM={data / 'N44E005.hgt'}",
            "POINTS_PER_IMAGE=100", f"OUTPUT_GCPS={tmp_path / 'g.gpkg'}",
            f"OUTPUT_MEASUREMENTS={tmp_path / 'm.csv'}")}
        # The reference model on the pair, the reference a raster input of
        # the model too (reference.tif.aux.xml and N44E005.hgt.aux.xml
        # appeared before, by the provider's model and by the file's path),
        # the DEM as the tile and as a VRT over it.
        for k, model in enumerate(_both_ways("rpcblock_reference_workflow")):
            for dem in ("N44E005.hgt", "N44E005.vrt"):
                out = tmp_path / f"{k}{dem}"
                runs[model, dem] = _model(
                    inputs, model, out, f"IMAGES={data / 'left_image.tif'}",
                    f"IMAGES={data / 'right_image.tif'}", "POINTS_PER_PAIR=40",
                    f"REFERENCE={data / 'reference.tif'}", f"DEM={data / dem}",
                    "POINTS_PER_IMAGE=100", "RESOLUTION=10",
                    f"referencegcps:REFERENCE_GCPS={out / 'g2.gpkg'}")
                assert len(list((out / "ortho").glob("*_ortho.tif"))) == 2, (model, dem)
        _check_untouched(runs, before, data)
        assert runs["referencegcps"][2]["N_GCPS"] >= 5
    finally:
        _set_read_only(data, False)
