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
    la = {f["point_id"]: f["lon"] for f in QgsVectorLayer(a["OUTPUT"]).getFeatures()}
    lb = {f["point_id"]: f["lon"] for f in QgsVectorLayer(b["OUTPUT"]).getFeatures()}
    d = np.array([la[k] - lb[k] for k in la])
    assert np.all(np.abs(d) > 1e-7)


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
