"""rpcblock:matchtiepoints on the real Pleiades crops of ../shared/data/shareloc
and ../shared/data/s2p_pair (crop RPCs), then the free-network adjustment on
the matched points (issues: tie points from the pixels; crop RPCs)."""

import numpy as np
import pytest
from helpers import recording_feedback, shared

pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")


@pytest.mark.parametrize("folder,names", [
    # Ventoux and Giza under --full: the quick suite keeps the crop-RPC pair.
    pytest.param("phr_ventoux_2013", ("left_image", "right_image"), marks=pytest.mark.slow),
    pytest.param("phr_gizeh", ("img1", "img2"), marks=pytest.mark.slow),
    ("s2p_pair", ("img_01", "img_02"))])
def test_matched_tie_points_adjust_to_a_fraction_of_a_pixel(provider, tmp_path, folder, names):
    """The matches join into two-image tie points over the overlap and a
    free network adjusts them to 0.3 px RMS or better (the correlation's
    precision; the vendor's relative bias, several pixels, is what the
    adjustment removes: the baseline is the RMS before it). The s2p pair's
    crop RPCs put their rasters far outside the image normalisation
    (LINE_OFF about 19,400 for 1,024 lines): the domain test in ground space
    keeps every match."""
    import processing
    from qgis.core import QgsVectorLayer
    from rpcblock.core.geometry.dem import write_geotiff
    base = ("s2p_pair",) if folder == "s2p_pair" else ("shareloc", folder)
    images = [shared(*base, n + ".tif") for n in names]
    if folder == "s2p_pair":
        dem = shared("s2p_pair", "dsm.tif")
    elif folder == "phr_gizeh":
        # No DEM comes with the Giza crops: a flat one near the plateau's height.
        dem = str(tmp_path / "flat.tif")
        write_geotiff(dem, np.full((40, 40), 80.0), (30.9, 0.01, 0.0, 30.2, 0.0, -0.01))
    else:
        dem = shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt")
    m = processing.run("rpcblock:matchtiepoints", {
        "IMAGES": images, "DEM": dem, "POINTS_PER_PAIR": 300,
        "OUTPUT_MEASUREMENTS": str(tmp_path / "tie.csv"),
        "OUTPUT_TIE_POINTS": str(tmp_path / "tie.gpkg")})
    assert m["N_POINTS"] >= 40 and m["N_MEASUREMENTS"] == 2 * m["N_POINTS"]
    pts = QgsVectorLayer(m["OUTPUT_TIE_POINTS"])
    assert pts.featureCount() == m["N_POINTS"]
    r = processing.run("rpcblock:geoposition", {
        "IMAGES": images, "MEASUREMENTS": m["OUTPUT_MEASUREMENTS"], "DEM": dem,
        "BIAS_MODEL": 0, "DEM_SIGMA": 10.0, "OUTPUT_POINTS": str(tmp_path / "points.gpkg"),
        "OUTPUT_RESIDUALS": str(tmp_path / "res.csv")})
    assert r["CONVERGED"] == 1 and r["RMS_PX_ALL"] <= 0.3
    res = QgsVectorLayer(r["OUTPUT_RESIDUALS"])
    assert res.featureCount() == m["N_MEASUREMENTS"]
    assert {f["status"] for f in res.getFeatures()} == {"used"}
    # The baseline: the same points before the adjustment (vendor RPCs).
    from rpcblock.core.adjust.kernel import IterationSettings, PointModel
    from rpcblock.core.adjust.start import initial_state, vendor_solution
    from rpcblock.core.data.block import BiasModel, Sigmas, build_problem
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.geometry.dem import Dem, VerticalReference
    from rpcblock.core.geometry.rpcformats import read_rpc
    rows = [(f["point_id"], f["image_id"], f["sample"], f["line"])
            for f in QgsVectorLayer(m["OUTPUT_MEASUREMENTS"]).getFeatures()]
    meas = Measurements.from_rows(*zip(*rows))
    models = {n: read_rpc(p) for n, p in zip(names, images)}
    problem = build_problem(models, meas, {}, {}, BiasModel.SHIFT, Sigmas(dem=10.0))
    core_dem = Dem.open(dem, VerticalReference.AUTO)
    start, _ = initial_state(problem, core_dem)
    before = vendor_solution(problem, core_dem, np.full(problem.n_points, PointModel.FREE), start,
                             IterationSettings())
    assert np.sqrt(np.mean(before.residuals ** 2)) > 2.0 * r["RMS_PX_ALL"]


def test_cells_without_texture_are_warned_with_their_count(provider, tmp_path):
    """The s2p pair with a quarter of the first image painted one grey
    (a cloud, a lake): the cells there find no feature even in their
    largest window, the log names how many and in which pair, and the
    matches elsewhere are still made. The baseline is the same run on the
    images as delivered: no such warning."""
    import processing
    from osgeo import gdal

    images = [shared("s2p_pair", n + ".tif") for n in ("img_01", "img_02")]
    dem = shared("s2p_pair", "dsm.tif")
    painted = str(tmp_path / "img_01.tif")
    ds = gdal.GetDriverByName("GTiff").CreateCopy(painted, gdal.Open(images[0]))
    band = ds.GetRasterBand(1)
    arr = band.ReadAsArray()
    h, w = arr.shape
    arr[: h // 2, : w // 2] = int(np.median(arr))
    band.WriteArray(arr)
    ds = None

    def run(first, name):
        fb = recording_feedback()
        out = processing.run("rpcblock:matchtiepoints", {
            "IMAGES": [first, images[1]], "DEM": dem, "POINTS_PER_PAIR": 300,
            "OUTPUT_MEASUREMENTS": str(tmp_path / f"{name}.csv")}, feedback=fb)
        return out, [t for t in fb.warnings if "no texture" in t]
    clean, clean_warnings = run(images[0], "clean")
    flat, flat_warnings = run(painted, "flat")
    assert clean_warnings == []
    assert len(flat_warnings) == 1 and "img_01 - img_02" in flat_warnings[0], flat_warnings
    n_flat = int(flat_warnings[0].split(" of ")[0])
    assert n_flat >= 10, flat_warnings
    assert 0 < flat["N_POINTS"] < clean["N_POINTS"]
