"""rpcblock:referencegcps in process, and geoposition on its output: the
reference GCPs weighted with their own sigmas, listed as ``reference``,
and a blunder among them flagged (issue 31)."""

import numpy as np
import pytest
from helpers import reference_block

pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")


@pytest.fixture(scope="module")
def ref_block(tmp_path_factory):
    return reference_block(str(tmp_path_factory.mktemp("refalg") / "b"), factors=(1.0,))


def _matched(ref_block, tmp_path, **extra):
    import processing
    b = ref_block
    return processing.run("rpcblock:referencegcps", {
        "IMAGES": sorted(b["paths"]["images"].values()), "REFERENCE": b["references"][1.0],
        "DEM": b["dem_path"], "DEM_VERTICAL": 0, "POINTS_PER_IMAGE": 64,
        "TIE_MEASUREMENTS": b["paths"]["measurements"],
        "OUTPUT_GCPS": str(tmp_path / "ref_gcps.gpkg"),
        "OUTPUT_MEASUREMENTS": str(tmp_path / "meas.csv"), **extra})


def _geoposition(ref_block, tmp_path, gcps, measurements, name):
    import processing
    b = ref_block
    return processing.run("rpcblock:geoposition", {
        "IMAGES": sorted(b["paths"]["images"].values()), "MEASUREMENTS": measurements,
        "GCPS": gcps, "CHECKPOINTS": b["paths"]["checkpoints"], "DEM": b["dem_path"],
        "DEM_VERTICAL": 0, "OUTPUT_POINTS": str(tmp_path / f"{name}_points.gpkg"),
        "OUTPUT_RESIDUALS": str(tmp_path / f"{name}_res.csv")})


def test_reference_gcps_layer_and_measurements(provider, ref_block, tmp_path):
    """OUTPUT_GCPS: PointZ in EPSG:4326, Z = h from the DEM, the sigmas and
    source fields geoposition reads; OUTPUT_MEASUREMENTS: the GCPs' rows,
    then the appended tie table's."""
    from qgis.core import QgsVectorLayer, QgsWkbTypes
    r = _matched(ref_block, tmp_path)
    layer = QgsVectorLayer(r["OUTPUT_GCPS"])
    assert layer.crs().authid() == "EPSG:4326"
    assert QgsWkbTypes.hasZ(layer.wkbType())
    feats = list(layer.getFeatures())
    assert len(feats) == r["N_GCPS"] >= 40
    dem = ref_block["dem"]
    for f in feats[:10]:
        p = f.geometry().constGet()
        assert p.z() == pytest.approx(f["h"]) and f["source"] == "reference"
        # The DEM's height at the point (metres; to the geometry's rounding).
        assert f["h"] == pytest.approx(float(dem.sample(np.array([p.x()]), np.array([p.y()]))[0]),
                                       abs=1e-3)
        assert f["sigma_plane"] == pytest.approx(5.0, rel=1e-6) and f["sigma_height"] == 5.0
    rows = [(f["point_id"], f["score"]) for f in QgsVectorLayer(r["OUTPUT_MEASUREMENTS"]).getFeatures()]
    n_tie = sum(1 for _ in open(ref_block["paths"]["measurements"])) - 1
    assert len(rows) == r["N_MEASUREMENTS"] == sum(f["n_images"] for f in feats) + n_tie
    assert all(p.startswith("REF") for p, _ in rows[:len(rows) - n_tie])


def test_geoposition_uses_reference_gcps_with_their_own_sigmas(provider, ref_block, tmp_path):
    """With the reference GCPs the check points come within 10 % of their
    plane error with the block's surveyed GCPs (the baseline: the same run
    with the simulator's GCPs; both are bounded by the check points' own
    measurement noise, 0.5 px = 2.5 m per axis);
    OUTPUT_POINTS lists them as 'reference'. A reference GCP moved by 60 m
    (12 reference pixels) is flagged as a blunder."""
    from qgis.core import QgsVectorLayer
    r = _matched(ref_block, tmp_path)
    with_ref = _geoposition(ref_block, tmp_path, r["OUTPUT_GCPS"], r["OUTPUT_MEASUREMENTS"],
                            "ref")
    surveyed = _geoposition(ref_block, tmp_path, ref_block["paths"]["gcps"],
                            ref_block["paths"]["measurements"], "surveyed")
    assert with_ref["CONVERGED"] == 1 and surveyed["CONVERGED"] == 1
    print("check points, plane / height RMS (m): reference GCPs "
          f"{with_ref['RMS_PLANE']:.2f} / {with_ref['RMS_Z']:.2f}, surveyed GCPs "
          f"{surveyed['RMS_PLANE']:.2f} / {surveyed['RMS_Z']:.2f}")
    assert with_ref["RMS_PLANE"] <= 1.1 * surveyed["RMS_PLANE"]
    roles = {f["point_id"]: f["role"] for f in QgsVectorLayer(with_ref["OUTPUT_POINTS"]).getFeatures()}
    assert {roles[p] for p in roles if p.startswith("REF")} == {"reference"}
    assert "control" not in roles.values()
    # A blunder: one GCP 60 m east of where the reference puts it.
    layer = QgsVectorLayer(r["OUTPUT_GCPS"])
    target = sorted(f["point_id"] for f in layer.getFeatures())[len(roles) // 7]
    layer.startEditing()
    for f in layer.getFeatures():
        if f["point_id"] == target:
            g = f.geometry()
            g.translate(60.0 / (111320.0 * np.cos(np.radians(f["lat"]))), 0.0)
            layer.changeGeometry(f.id(), g)
    assert layer.commitChanges()
    bad = _geoposition(ref_block, tmp_path, r["OUTPUT_GCPS"], r["OUTPUT_MEASUREMENTS"], "bad")
    flagged = {f["point_id"] for f in QgsVectorLayer(bad["OUTPUT_RESIDUALS"]).getFeatures()
               if str(f["flagged"]) == "1"}
    assert target in flagged, (target, sorted(flagged)[:10])


def test_a_reference_without_crs_is_a_clear_error(provider, ref_block, tmp_path):
    import processing
    from osgeo import gdal
    from qgis.core import QgsProcessingException
    path = str(tmp_path / "nocrs.tif")
    ds = gdal.GetDriverByName("GTiff").CreateCopy(path, gdal.Open(ref_block["references"][1.0]))
    ds.SetProjection("")
    ds = None
    with pytest.raises(QgsProcessingException, match="no CRS"):
        processing.run("rpcblock:referencegcps", {
            "IMAGES": sorted(ref_block["paths"]["images"].values()), "REFERENCE": path,
            "DEM": ref_block["dem_path"], "OUTPUT_GCPS": str(tmp_path / "g.gpkg"),
            "OUTPUT_MEASUREMENTS": str(tmp_path / "m.csv")})
