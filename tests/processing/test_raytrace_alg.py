"""rpcblock:raytrace in process."""

import numpy as np
import pytest


def _run(params):
    import processing
    return processing.run("rpcblock:raytrace", params)


def test_raytrace_writes_one_feature_per_point(provider, small_block, tmp_path):
    from qgis.core import QgsVectorLayer
    out = str(tmp_path / "points.gpkg")
    res = _run({"IMAGES": small_block["images"], "MEASUREMENTS": small_block["measurements"],
                "DEM": small_block["dem"], "OUTPUT": out})
    assert res["N_POINTS"] == 25 and res["N_FAILED"] == 0
    layer = QgsVectorLayer(res["OUTPUT"], "pts", "ogr")
    assert layer.featureCount() == 25
    names = layer.fields().names()
    for f in ("point_id", "lon", "lat", "h", "n_images", "spread_m"):
        assert f in names
    feats = {f["point_id"]: f for f in layer.getFeatures()}
    k = 4
    f = feats[f"P{k + 1}"]
    # Image b is biased by 3 samples; the mean lies between the two rays.
    assert f["n_images"] == 2
    assert 0.3 < f["spread_m"] < 2.0           # 1.5 px of QuickBird (~0.6 m GSD)
    assert abs(f["lon"] - small_block["lon"][k]) < 1e-4
    assert f.geometry().constGet().z() == pytest.approx(f["h"])


def test_corner_convention_shifts_by_half_a_pixel(provider, small_block, tmp_path):
    from qgis.core import QgsVectorLayer
    only_a = str(tmp_path / "only_a.csv")
    lines = open(small_block["measurements"]).read().splitlines()
    open(only_a, "w").write("\n".join([lines[0]] + [r for r in lines[1:] if ",img_a," in r]))
    a = _run({"IMAGES": small_block["images"][:1], "MEASUREMENTS": only_a,
              "DEM": small_block["dem"], "OUTPUT": str(tmp_path / "a.gpkg")})
    b = _run({"IMAGES": small_block["images"][:1], "MEASUREMENTS": only_a,
              "DEM": small_block["dem"], "PIXEL_CONVENTION": 1, "OUTPUT": str(tmp_path / "b.gpkg")})
    la = {f["point_id"]: (f["lon"], f["lat"]) for f in QgsVectorLayer(a["OUTPUT"]).getFeatures()}
    lb = {f["point_id"]: (f["lon"], f["lat"]) for f in QgsVectorLayer(b["OUTPUT"]).getFeatures()}
    # The reference: the core's ray tracing of the same measurements, moved
    # by half a pixel up and left (the corner convention's centre of the
    # first pixel is (0.5, 0.5)).
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.raytrace import trace_points
    from rpcblock.core.geometry.rpcformats import read_rpc
    rows = [r.split(",") for r in open(only_a).read().splitlines()[1:]]
    rpc = read_rpc(small_block["images"][0])
    sample = np.array([float(r[2]) for r in rows])
    line = np.array([float(r[3]) for r in rows])
    ref = trace_points({rpc.image_id: rpc}, np.array([r[0] for r in rows]),
                       np.array([rpc.image_id] * len(rows)), sample - 0.5, line - 0.5,
                       Dem.open(small_block["dem"]))
    index = {p: k for k, p in enumerate(ref.point_id.tolist())}
    for pid, (lon, lat) in lb.items():
        k = index[pid]
        assert lon == pytest.approx(ref.lon[k], abs=1e-9) and lat == pytest.approx(ref.lat[k],
                                                                                  abs=1e-9)
        # Half a pixel of this QuickBird-like image is about 0.3 m on the ground.
        shift = np.hypot((la[pid][0] - lon) * 85e3, (la[pid][1] - lat) * 111e3)
        assert 0.1 < shift < 1.0


def test_missing_field_is_named(provider, small_block, tmp_path):
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="no field 'img'"):
        _run({"IMAGES": small_block["images"], "MEASUREMENTS": small_block["measurements"],
              "IMAGE_ID_FIELD": "img", "DEM": small_block["dem"],
              "OUTPUT": str(tmp_path / "x.gpkg")})


def test_measurement_of_unknown_image_is_named(provider, small_block, tmp_path):
    from qgis.core import QgsProcessingException
    with pytest.raises(QgsProcessingException, match="img_b"):
        _run({"IMAGES": small_block["images"][:1], "MEASUREMENTS": small_block["measurements"],
              "DEM": small_block["dem"], "OUTPUT": str(tmp_path / "x.gpkg")})
