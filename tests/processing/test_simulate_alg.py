"""rpcblock:simulateblock writes a block that GDAL, QGIS and rpcblock:raytrace read."""

import json
import os

import numpy as np
import pytest


@pytest.fixture(scope="module")
def th1_folder(provider, tmp_path_factory):
    import processing
    folder = str(tmp_path_factory.mktemp("sim") / "th1")
    res = processing.run("rpcblock:simulateblock", {"PRESET": 0, "DEMS": [1],
                                                    "OUTPUT_FOLDER": folder})
    assert res["N_IMAGES"] == 12
    return folder


def test_files_open_in_gdal_and_qgis(th1_folder):
    from osgeo import gdal
    from qgis.core import QgsRasterLayer, QgsVectorLayer
    images = sorted(os.listdir(os.path.join(th1_folder, "images")))
    assert len(images) == 12
    for name in images:
        path = os.path.join(th1_folder, "images", name)
        ds = gdal.Open(path)
        assert len(ds.GetMetadata("RPC")) >= 14
        assert QgsRasterLayer(path, name).isValid()
    dem = QgsRasterLayer(os.path.join(th1_folder, "dems", "srtm_like.tif"), "dem")
    assert dem.isValid() and dem.crs().authid() == "EPSG:4326"
    for name, count in (("gcps.gpkg", 8), ("checkpoints.gpkg", 18), ("surveyed.gpkg", 26),
                        ("truth.gpkg", 58)):
        layer = QgsVectorLayer(os.path.join(th1_folder, name), name)
        assert layer.isValid() and layer.featureCount() == count, name
    meas = QgsVectorLayer(os.path.join(th1_folder, "measurements.csv"), "m")
    assert meas.fields().names() == ["point_id", "image_id", "sample", "line"]
    summary = json.load(open(os.path.join(th1_folder, "block.json")))
    assert max(i["rpc_fit_max_px"] for i in summary["images"]) < 0.01
    assert set(summary["dems"]) == {"srtm_like"}


def test_raytrace_runs_on_the_simulated_block(th1_folder, tmp_path):
    import processing
    from qgis.core import QgsVectorLayer
    imgs = [os.path.join(th1_folder, "images", n)
            for n in sorted(os.listdir(os.path.join(th1_folder, "images")))]
    res = processing.run("rpcblock:raytrace", {
        "IMAGES": imgs, "MEASUREMENTS": os.path.join(th1_folder, "measurements.csv"),
        "DEM": os.path.join(th1_folder, "dems", "srtm_like.tif"),
        "OUTPUT": str(tmp_path / "rt.gpkg")})
    assert res["N_POINTS"] == 58 and res["N_FAILED"] == 0
    truth = {f["point_id"]: f for f in QgsVectorLayer(os.path.join(th1_folder, "truth.gpkg")).getFeatures()}
    err = []
    for f in QgsVectorLayer(res["OUTPUT"]).getFeatures():
        t = truth[f["point_id"]]
        err.append(np.hypot((f["lon"] - t.geometry().constGet().x()) * 87_000,
                            (f["lat"] - t.geometry().constGet().y()) * 111_000))
    # The error a ray-traced point is expected to have, from the block's own
    # summary: the vendor RPCs' ground error (RMS over the images) and the
    # DEM's error seen through the widest view (25 degrees off nadir).
    summary = json.load(open(os.path.join(th1_folder, "block.json")))
    vendor = np.sqrt(np.mean([im["vendor_error_rms_m"] ** 2 for im in summary["images"]]))
    dem = summary["dems"]["srtm_like"]["rms_error_at_points_m"] * np.tan(np.radians(25.0))
    expected = float(np.hypot(vendor, dem))
    # Measured: a median of 4.40 m against 6.05 m expected (the DEM term
    # takes the widest view for every image).
    assert 0.3 * expected < np.median(err) < 1.5 * expected, (np.median(err), expected)


def test_bad_overrides_are_named(provider, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="unknown field"):
        processing.run("rpcblock:simulateblock", {"PRESET": 0, "DEMS": [],
                                                  "OVERRIDES": '{"reliefs": 3}',
                                                  "OUTPUT_FOLDER": str(tmp_path / "x")})
    assert not os.path.exists(str(tmp_path / "x" / "measurements.csv"))
