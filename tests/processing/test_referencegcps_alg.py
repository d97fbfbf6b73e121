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
        assert p.z() == pytest.approx(f["height"]) and f["source"] == "reference"
        # The DEM's height at the point (metres; to the geometry's rounding).
        assert f["height"] == pytest.approx(float(dem.sample(np.array([p.x()]), np.array([p.y()]))[0]),
                                       abs=1e-3)
        assert f["sigma_plane"] == pytest.approx(5.0, rel=1e-3) and f["sigma_height"] == 5.0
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
    points = list(QgsVectorLayer(with_ref["OUTPUT_POINTS"]).getFeatures())
    roles = {f["point_id"]: f["role"] for f in points}
    assert {roles[p] for p in roles if p.startswith("REF")} == {"reference"}
    assert "control" not in roles.values()
    # One pass of nadir scenes: the rays see no heights, a reference GCP's
    # comes from the DEM (no survey); the surveyed GCPs' from their survey.
    assert {f["height_source"] for f in points if f["role"] == "reference"} == {"dem"}
    by_survey = list(QgsVectorLayer(surveyed["OUTPUT_POINTS"]).getFeatures())
    assert {f["height_source"] for f in by_survey if f["role"] == "control"} == {"survey"}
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


def test_reference_gcps_the_intake_leaves_out_are_listed_as_reference(provider, ref_block,
                                                                       tmp_path):
    """Reference GCPs keep their role where the intake leaves them out: a
    GCP measured twice at different pixels in one image (both rows
    excluded) in the residual table, and a GCP whose measurements are all
    removed in the adjusted points (ignored, at its position); the tie
    points' rows left out keep theirs."""
    import csv

    from qgis.core import QgsVectorLayer
    r = _matched(ref_block, tmp_path)
    with open(r["OUTPUT_MEASUREMENTS"], newline="") as f:
        rows = list(csv.DictReader(f))
    ref_ids = sorted({row["point_id"] for row in rows if row["point_id"].startswith("REF")})
    twice, unmeasured = ref_ids[0], ref_ids[1]
    first = next(row for row in rows if row["point_id"] == twice)
    extra = dict(first, sample=str(float(first["sample"]) + 7.0))
    rows = [row for row in rows if row["point_id"] != unmeasured] + [extra]
    edited = str(tmp_path / "edited.csv")
    with open(edited, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    out = _geoposition(ref_block, tmp_path, r["OUTPUT_GCPS"], edited, "left_out")
    res = [f for f in QgsVectorLayer(out["OUTPUT_RESIDUALS"]).getFeatures()
           if f["point_id"] == twice and f["image_id"] == first["image_id"]]
    assert len(res) == 2 and {f["status"] for f in res} == {"excluded: conflicting duplicate"}
    assert {f["role"] for f in res} == {"reference"}
    points = {f["point_id"]: f for f in QgsVectorLayer(out["OUTPUT_POINTS"]).getFeatures()}
    assert points[unmeasured]["role"] == "reference"
    assert points[unmeasured]["status"] == "ignored: no measurement"
    assert {points[p]["role"] for p in ref_ids if p in points} == {"reference"}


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


def _ventoux_rasters(folder):
    """RPC VRTs over the Ventoux crops' pixels (the crops' .geom RPCs of the
    full scenes shifted to their first pixel): left, right with the
    artificially biased RPC, and right with the unbiased one (in a
    subfolder: the same image id)."""
    import os

    from osgeo import gdal
    from rpcblock.core.geometry.rpcformats import (crop_offset, read_rpc_file,
                                                   shift_image_origin, write_rpc_vrt)
    from helpers import shared

    def vrt(path, geom, pixels):
        md = read_rpc_file(shared("shareloc", "phr_ventoux_2013", geom)).metadata
        tif = shared("shareloc", "phr_ventoux_2013", pixels)
        md = shift_image_origin(md, *crop_offset(gdal.Open(tif)))
        os.makedirs(os.path.dirname(path), exist_ok=True)
        return write_rpc_vrt(path, md, None, None, pixels=tif)
    return (vrt(os.path.join(folder, "left.vrt"), "left_image.geom", "left_image.tif"),
            vrt(os.path.join(folder, "right.vrt"), "right_image_bias.geom", "right_image.tif"),
            vrt(os.path.join(folder, "unbiased", "right.vrt"), "right_image.geom",
                "right_image.tif"))


def _physical_bias():
    """The artificial bias of right_image_bias.geom against the physical
    model: its projection of the right scene's direct-location grid nodes
    (lon, lat at 485 m) minus their pixels (GDAL's corner convention, -0.5
    px to the RPC's); (sample, line) pixels, mean over the nodes."""
    from osgeo import gdal
    from rpcblock.core.geometry.rpcformats import read_rpc
    from helpers import shared
    ds = gdal.Open(shared("shareloc", "phr_ventoux_2013",
                          "GRID_PHR1B_P_201308051042523_SEN_690908101-002.tif"))
    a, gt = ds.ReadAsArray(), ds.GetGeoTransform()
    rows, cols = np.mgrid[0:a.shape[1], 0:a.shape[2]]
    col, row = gt[0] + gt[1] * cols.ravel(), gt[3] + gt[5] * rows.ravel()
    m = read_rpc(shared("shareloc", "phr_ventoux_2013", "right_image_bias.geom"))
    s, l = m.project(a[2].ravel(), a[3].ravel(), np.full(col.size, 485.0))
    return np.array([np.mean(s - (col - 0.5)), np.mean(l - (row - 0.5))])


@pytest.mark.slow
def test_ventoux_artificial_bias_is_recovered_from_a_reference_made_of_the_left_image(
        provider, tmp_path):
    """A reference orthoimage (1 m, UTM 31N) of the left Pléiades crop made
    with its own RPC and the SRTM tile; reference GCPs in the right crop
    whose RPC carries the artificial bias. Their offset from the biased
    RPC's prediction is the artificial bias plus the pair's own relative
    error (the left RPC made the reference): that error, measured
    independently by the tie points of the unbiased pair (right pixel minus
    the prediction from the left ray on the DEM, the reference's geometry),
    is taken off. What remains must equal the bias against the physical
    model's grid within 0.3 px."""
    import processing
    from qgis.core import QgsVectorLayer
    from rpcblock.core.geometry.dem import Dem, VerticalReference
    from rpcblock.core.geometry.raytrace import trace
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.ortho import orthorectify
    from helpers import shared
    left, right, unbiased = _ventoux_rasters(str(tmp_path))
    dem_path = shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt")
    ref = orthorectify(left, dem_path, str(tmp_path / "reference.tif"), 1.0, 32631,
                       VerticalReference.AUTO)
    r = processing.run("rpcblock:referencegcps", {
        "IMAGES": [right], "REFERENCE": ref, "DEM": dem_path, "DEM_VERTICAL": 3,
        "POINTS_PER_IMAGE": 400, "OUTPUT_GCPS": str(tmp_path / "gcps.gpkg"),
        "OUTPUT_MEASUREMENTS": str(tmp_path / "meas.csv")})
    assert r["N_GCPS"] >= 30
    gcp = {f["point_id"]: (f["lon"], f["lat"], f["height"])
           for f in QgsVectorLayer(r["OUTPUT_GCPS"]).getFeatures()}
    rows = [(f["point_id"], float(f["sample"]), float(f["line"]))
            for f in QgsVectorLayer(r["OUTPUT_MEASUREMENTS"]).getFeatures()]
    biased = read_rpc(right)
    xyz = np.array([gcp[p] for p, _, _ in rows])
    ps, pl = biased.project(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    found = np.array([(s, l) for _, s, l in rows])
    offset = np.mean(found - np.stack([ps, pl], axis=1), axis=0)
    t = processing.run("rpcblock:matchtiepoints", {
        "IMAGES": [left, unbiased], "DEM": dem_path, "POINTS_PER_PAIR": 300,
        "OUTPUT_MEASUREMENTS": str(tmp_path / "tie.csv")})
    tie = {}
    for f in QgsVectorLayer(t["OUTPUT_MEASUREMENTS"]).getFeatures():
        tie.setdefault(f["point_id"], {})[f["image_id"]] = (float(f["sample"]), float(f["line"]))
    pairs = np.array([(v["left"] + v["right"]) for v in tie.values() if len(v) == 2])
    dem = Dem.open(dem_path, VerticalReference.AUTO)
    g = trace(read_rpc(left), pairs[:, 0], pairs[:, 1], dem)
    qs, ql = read_rpc(unbiased).project(g.lon, g.lat, g.h)
    # The pair's relative error drifts over the crop: an affine fit of the
    # tie points' offsets over the right image, taken where the GCPs are.
    design = np.column_stack([np.ones_like(qs), qs, ql])
    fit = np.linalg.lstsq(design, pairs[:, 2:] - np.stack([qs, ql], axis=1), rcond=None)[0]
    relative = np.mean(np.column_stack([np.ones(len(found)), found]) @ fit, axis=0)
    known = -_physical_bias()
    recovered = offset - relative
    print(f"Ventoux: {len(rows)} reference GCPs, offset from the biased RPC {offset.round(2)} px, "
          f"the pair's relative error from {len(pairs)} tie points {relative.round(2)} px, "
          f"recovered {recovered.round(2)} px, known (physical model) {known.round(3)} px")
    assert np.all(np.abs(recovered - known) <= 0.3), (recovered, known)


@pytest.mark.slow
def test_the_reference_model_runs_end_to_end(provider, ref_block, tmp_path):
    """models/rpcblock_reference_workflow.model3 on the small rendered
    block: tie points, reference GCPs, geoposition, refined RPCs and one
    orthoimage per image; its adjusted points list the reference GCPs."""
    import os

    import processing
    from qgis.core import QgsVectorLayer
    b = ref_block
    r = processing.run("rpcblock:rpcblock_reference_workflow", {
        "IMAGES": sorted(b["paths"]["images"].values()), "REFERENCE": b["references"][1.0],
        "MAX_SHIFT_M": 50.0, "POINTS_PER_IMAGE": 64, "POINTS_PER_PAIR": 100,
        "DEM": b["dem_path"], "DEM_VERTICAL": 0, "DEM_SIGMA": 5.0, "METHOD": 3,
        "RESOLUTION": 10.0,
        "referencegcps:REFERENCE_GCPS": str(tmp_path / "ref_gcps.gpkg"),
        "matchtiepoints:MATCHED_TIE_POINTS": str(tmp_path / "tie.gpkg"),
        "geoposition:ADJUSTED_POINTS": str(tmp_path / "points.gpkg"),
        "geoposition:IMAGE_PARAMETERS": str(tmp_path / "images.csv"),
        "geoposition:RESIDUALS": str(tmp_path / "res.csv"),
        "geoposition:REPORT": str(tmp_path / "report.html"),
        "exportrpc:REFINED_RPC_FOLDER": str(tmp_path / "rpc"),
        "orthorectify:ORTHOIMAGE_FOLDER": str(tmp_path / "ortho")})
    roles = [f["role"] for f in QgsVectorLayer(r["geoposition:ADJUSTED_POINTS"]).getFeatures()]
    assert roles.count("reference") >= 40 and "tie" in roles
    assert len([n for n in os.listdir(tmp_path / "ortho") if n.endswith(".tif")]) == \
        len(b["paths"]["images"])
