"""rpcblock:rpcraster and rpcblock:importmeasurements in process, on the real
data of ../shared/data (SPOT-7 DIMAP RPCs and MMVII tie points, Pleiades
crops with .geom RPCs), chained into geoposition as a user would."""

import os

import numpy as np
import pytest
from helpers import shared


def test_rpcraster_makes_images_of_dimap_files_and_crops(provider, tmp_path):
    import processing
    from qgis.core import QgsRasterLayer
    from rpcblock.core.geometry.rpcformats import read_rpc
    res = processing.run("rpcblock:rpcraster", {
        "FILES": [shared("spot_tibesti", "RPC_1A.xml"),
                  shared("shareloc", "phr_ventoux_2013", "left_image.tif")],
        "IMAGE_IDS": "PMUL-SPOT_1A,left", "OUTPUT_FOLDER": str(tmp_path)})
    spot, left = res["OUTPUT_LAYERS"]
    assert os.path.basename(spot) == "PMUL-SPOT_1A.vrt" and os.path.basename(left) == "left.vrt"
    from osgeo import gdal

    # QGIS opens them (through a warped view of the RPCs); GDAL sees the
    # sensor geometry.
    assert QgsRasterLayer(spot).isValid() and QgsRasterLayer(left).isValid()
    assert (gdal.Open(spot).RasterXSize, gdal.Open(spot).RasterYSize) == (26917, 15189)
    assert (gdal.Open(left).RasterXSize, gdal.Open(left).RasterYSize) == (500, 500)
    # The VRTs carry the models as read from the sources, crop shift included.
    a = read_rpc(left)
    b = read_rpc(shared("shareloc", "phr_ventoux_2013", "left_image.tif"))
    assert a.samp_off == b.samp_off and a.line_off == b.line_off
    assert np.array_equal(a.samp_num, b.samp_num)
    assert not any(p.endswith(".part") for p in os.listdir(tmp_path))


def test_rpcraster_refuses_before_writing(provider, tmp_path):
    import processing
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="2 image ids given for 1 files"):
        processing.run("rpcblock:rpcraster", {"FILES": [shared("spot_tibesti", "RPC_1A.xml")],
                                              "IMAGE_IDS": "a,b",
                                              "OUTPUT_FOLDER": str(tmp_path / "out")})
    with pytest.raises(QgsProcessingException, match="GDAL cannot open .*README.md"):
        processing.run("rpcblock:rpcraster", {
            "FILES": [shared("spot_tibesti", "RPC_1A.xml"), shared("spot_tibesti", "README.md")],
            "OUTPUT_FOLDER": str(tmp_path / "out2")})
    assert not os.path.exists(tmp_path / "out2" / "RPC_1A.vrt")
    phr = shared("shareloc", "phr_ventoux_2013", "RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML")
    with pytest.raises(QgsProcessingException, match="give WIDTH and HEIGHT"):
        processing.run("rpcblock:rpcraster", {"FILES": [phr], "OUTPUT_FOLDER": str(tmp_path / "o3")})
    res = processing.run("rpcblock:rpcraster", {"FILES": [phr], "WIDTH": 39182, "HEIGHT": 41801,
                                                "OUTPUT_FOLDER": str(tmp_path / "o3")})
    from osgeo import gdal
    ds = gdal.Open(res["OUTPUT_LAYERS"][0])
    assert (ds.RasterXSize, ds.RasterYSize) == (39182, 41801) and ds.GetMetadata("RPC")


def test_import_pairs_into_the_measurement_contract(provider, tmp_path):
    """Two OTB pair files sharing a pixel: one three-image point; OTB's
    physical coordinates (first pixel centre at 0.5) become the RPC
    convention (0)."""
    import processing
    from qgis.core import QgsVectorLayer
    (tmp_path / "A__B.txt").write_text("10.5\t20.5\t110.5\t120.5\n30.5\t40.5\t130.5\t140.5\n")
    (tmp_path / "B__C.txt").write_text("110.5\t120.5\t210.5\t220.5\n")
    res = processing.run("rpcblock:importmeasurements", {
        "FORMAT": 1, "FILES": [str(tmp_path / "A__B.txt"), str(tmp_path / "B__C.txt")],
        "OUTPUT": str(tmp_path / "m.csv")})
    assert res["N_MEASUREMENTS"] == 5 and res["N_POINTS"] == 2
    rows = [(f["point_id"], f["image_id"], f["sample"], f["line"])
            for f in QgsVectorLayer(res["OUTPUT"]).getFeatures()]
    assert ("M0", "C", 210.0, 220.0) in [(p, i, float(s), float(l)) for p, i, s, l in rows]


@pytest.mark.slow
def test_the_spot_pair_from_files_to_refined_rpcs(provider, tmp_path):
    """The README's real-data job: VRTs of the DIMAP files, the MMVII tie
    points, a flat DEM, the default method, free network: converges, tie
    residuals at 0.2 px or less, an anomaly-free intake, refined RPCs."""
    import processing
    from rpcblock.core.geometry.dem import write_geotiff
    vrts = processing.run("rpcblock:rpcraster", {
        "FILES": [shared("spot_tibesti", f"RPC_{k}.xml") for k in ("1A", "1B")],
        "IMAGE_IDS": "PMUL-SPOT_1A,PMUL-SPOT_1B", "OUTPUT_FOLDER": str(tmp_path / "images")})
    meas = processing.run("rpcblock:importmeasurements", {
        "FORMAT": 0, "FILES": [shared("spot_tibesti", f"PMUL-SPOT_{k}.tif.csv")
                               for k in ("1A", "1B")], "OUTPUT": str(tmp_path / "tie.csv")})
    dem = str(tmp_path / "flat.tif")
    write_geotiff(dem, np.full((60, 60), 1340.0), (16.4, 0.01, 0.0, 20.95, 0.0, -0.01))
    res = processing.run("rpcblock:geoposition", {
        "IMAGES": vrts["OUTPUT_LAYERS"], "MEASUREMENTS": meas["OUTPUT"], "DEM": dem,
        "DEM_SIGMA": 50.0, "OUTPUT_POINTS": str(tmp_path / "points.gpkg"),
        "OUTPUT_RPC_FOLDER": str(tmp_path / "refined")})
    assert res["CONVERGED"] == 1 and res["ITERATIONS"] <= 30
    assert res["RMS_PX"] <= 0.2 and res["N_ANOMALIES"] == 0
    assert sorted(os.listdir(tmp_path / "refined")) == sorted(
        f"PMUL-SPOT_{k}{ext}" for k in ("1A", "1B") for ext in ("_RPC.TXT", ".vrt"))
