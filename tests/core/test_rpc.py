"""RPC model against GDAL's RPC transformer on every real RPC file in ../shared/data."""

import numpy as np
import pytest
from osgeo import gdal
from rpcblock.core.errors import RpcError
from rpcblock.core.geometry.rpc import PixelConvention, RpcModel, from_rpc_pixels, to_rpc_pixels
from rpcblock.core.geometry.rpcformats import read_rpc

gdal.UseExceptions()


def _domain_points(model, n, rng, extent=1.0):
    lon = model.lon_off + rng.uniform(-extent, extent, n) * abs(model.lon_scale)
    lat = model.lat_off + rng.uniform(-extent, extent, n) * abs(model.lat_scale)
    h = model.height_off + rng.uniform(-extent, extent, n) * abs(model.height_scale)
    return lon, lat, h


def test_every_shared_format_is_read(rpc_rasters):
    # 17 sidecar/embedded formats and 7 inline oracle RPCs: all must parse.
    assert len(rpc_rasters) >= 24
    for label, path in rpc_rasters.items():
        m = read_rpc(path)
        assert m.line_num.shape == (20,), label
        assert m.samp_den[0] != 0, label


def test_projection_matches_gdal(rpc_rasters, rng):
    """Ground to image equals GDAL's RPC transformer within 1e-6 pixel, after
    GDAL's +0.5 corner convention, at 3000 random points across each RPC domain."""
    worst = {}
    for label, path in rpc_rasters.items():
        m = read_rpc(path)
        lon, lat, h = _domain_points(m, 3000, rng)
        s, l = m.project(lon, lat, h)
        t = gdal.Transformer(gdal.Open(path), None, ["METHOD=RPC"])
        out, ok = t.TransformPoints(1, list(zip(lon.tolist(), lat.tolist(), h.tolist())))
        out = np.array(out)
        ok = np.array(ok, dtype=bool)
        assert ok.all(), label
        err = np.maximum(np.abs(out[:, 0] - 0.5 - s), np.abs(out[:, 1] - 0.5 - l))
        worst[label] = err.max()
    bad = {k: v for k, v in worst.items() if v > 1e-6}
    assert not bad, bad


def test_partials_match_finite_differences(rpc_rasters, rng):
    for label, path in rpc_rasters.items():
        m = read_rpc(path)
        lon, lat, h = _domain_points(m, 200, rng)
        _, _, J = m.project_with_partials(lon, lat, h)
        steps = (abs(m.lon_scale) * 1e-6, abs(m.lat_scale) * 1e-6, abs(m.height_scale) * 1e-6)
        for k, d in enumerate(steps):
            delta = [0.0, 0.0, 0.0]
            delta[k] = d
            sp, lp = m.project(lon + delta[0], lat + delta[1], h + delta[2])
            sm, lm = m.project(lon - delta[0], lat - delta[1], h - delta[2])
            for row, (p, q) in enumerate(((sp, sm), (lp, lm))):
                fd = (p - q) / (2 * d)
                # In pixels per normalised unit all three columns are comparable;
                # rounding in the difference quotient is ~1e-16 * 1e4 px / 1e-6.
                norm = np.abs(J[:, row, :] * np.array([abs(m.lon_scale), abs(m.lat_scale),
                                                       abs(m.height_scale)])).max()
                err = np.abs(J[:, row, k] - fd) * steps[k] / 1e-6
                assert err.max() < 1e-6 * norm + 1e-6, (label, row, k, err.max(), norm)


def test_localize_inverts_projection(rpc_rasters, rng):
    """Image points across the image domain, at heights across the height
    domain, localised and projected back."""
    for label, path in rpc_rasters.items():
        m = read_rpc(path)
        s = m.samp_off + rng.uniform(-0.9, 0.9, 500) * abs(m.samp_scale)
        l = m.line_off + rng.uniform(-0.9, 0.9, 500) * abs(m.line_scale)
        h = m.height_off + rng.uniform(-0.9, 0.9, 500) * abs(m.height_scale)
        r = m.localize(s, l, h)
        assert r.converged.all(), label
        s2, l2 = m.project(r.lon, r.lat, h)
        assert np.abs(s2 - s).max() < 1e-6 and np.abs(l2 - l).max() < 1e-6, label


def test_localize_matches_gdal_oracle(oracle):
    """Every oracle case without a DEM (GDAL's expected values from its own
    autotest): image to ground at a height (the input's, plus RPC_HEIGHT),
    within the case's tolerance; ground to image within its tolerance; and
    the case GDAL fails (a height far outside the RPC's domain) does not
    converge here either. The DEM cases are in test_raytrace."""
    from rpcblock.core.geometry.rpc import RpcModel as Model
    checked = []
    for case in oracle["cases"]:
        if "dem" in case:
            continue
        md = dict(oracle["rpc_definitions"][case["rpc"]]["rpc"])
        md.update(case.get("rpc_override", {}))
        m = Model.from_metadata(md, case["id"])
        extra = sum(float(o.split("=")[1]) for o in case["options"] if o.startswith("RPC_HEIGHT="))
        if case["direction"] == "image_to_ground":
            px, ln, h = case["input"]
            s, l = to_rpc_pixels(px, ln, PixelConvention.CORNER)
            r = m.localize(s, l, h + extra)
            if case["expected"] == "failure":
                assert not r.converged[0], case["id"]
            else:
                assert r.converged[0], case["id"]
                assert abs(r.lon[0] - case["expected"][0]) < case["tol"], case["id"]
                assert abs(r.lat[0] - case["expected"][1]) < case["tol"], case["id"]
        else:
            lon, lat, h = case["input"]
            s, l = from_rpc_pixels(*m.project([lon], [lat], [h]), PixelConvention.CORNER)
            assert abs(s[0] - case["expected"][0]) < case["tol"], case["id"]
            assert abs(l[0] - case["expected"][1]) < case["tol"], case["id"]
        checked.append(case["id"])
    assert sorted(checked) == ["qb_fwd_h0", "qb_fwd_h30", "qb_inv_h30", "qb_rpc_height_30",
                               "rpc5395_fwd", "t11_h1150", "t11_h4000_fails"]


def test_pixel_conventions_round_trip():
    # The dialogs' option order: 0 centre (RPC), 1 corner (GDAL, QGIS).
    assert PixelConvention(0) is PixelConvention.CENTER
    assert PixelConvention(1) is PixelConvention.CORNER
    s, l = to_rpc_pixels([0.5, 10.5], [0.5, 3.5], PixelConvention.CORNER)
    assert np.allclose(s, [0, 10]) and np.allclose(l, [0, 3])
    s2, l2 = from_rpc_pixels(s, l, PixelConvention.CORNER)
    assert np.allclose(s2, [0.5, 10.5]) and np.allclose(l2, [0.5, 3.5])
    s3, _ = to_rpc_pixels([4.0], [4.0])
    assert s3[0] == 4.0


def test_domain_excess_flags_extrapolation(rpc_rasters):
    m = read_rpc(rpc_rasters["qb_vrt"])
    inside = m.domain_excess(m.lon_off, m.lat_off, m.height_off)
    outside = m.domain_excess(m.lon_off + 3 * m.lon_scale, m.lat_off, m.height_off)
    assert inside == 0 and outside == pytest.approx(3.0)


def test_metadata_round_trip(rpc_rasters, rng):
    m = read_rpc(rpc_rasters["wv3_rpb"])
    m2 = RpcModel.from_metadata(m.to_metadata(), "copy")
    lon, lat, h = _domain_points(m, 50, rng)
    assert np.array_equal(np.stack(m.project(lon, lat, h)), np.stack(m2.project(lon, lat, h)))


@pytest.mark.parametrize("key,value,words", [
    ("LINE_OFF", None, "LINE_OFF is missing"),
    ("SAMP_SCALE", "abc", "SAMP_SCALE = 'abc' is not a number"),
    ("LINE_NUM_COEFF", "1 2 3", "holds 3 coefficients"),
    ("LAT_SCALE", "0", "LAT_SCALE is zero"),
    ("LINE_SCALE", "0", "LINE_SCALE is zero"),
    ("HEIGHT_SCALE", "0", "HEIGHT_SCALE is zero"),
    ("HEIGHT_OFF", "inf", "HEIGHT_OFF is not finite"),
    ("SAMP_DEN_COEFF", None, "SAMP_DEN_COEFF is missing"),
    ("LINE_DEN_COEFF", "1 x 3", "holds a value that is not a number"),
])
def test_malformed_metadata_is_named(rpc_rasters, key, value, words):
    """The message names the image, the field and the source, whole."""
    from osgeo import gdal as g
    md = dict(g.Open(rpc_rasters["qb_vrt"]).GetMetadata("RPC"))
    if value is None:
        del md[key]
    else:
        md[key] = value
    with pytest.raises(RpcError, match=words) as info:
        RpcModel.from_metadata(md, "scene_7", source="scene_7.tif")
    assert str(info.value).startswith(f"Image 'scene_7': RPC field {key} ")
    assert str(info.value).endswith(" (scene_7.tif).")
    with pytest.raises(RpcError, match=r"\(scene_7\)\.$"):       # no source: the image id
        RpcModel.from_metadata(md, "scene_7")


def test_coefficients_separated_by_commas_or_spaces_read_the_same(rpc_rasters):
    from osgeo import gdal as g
    md = dict(g.Open(rpc_rasters["qb_vrt"]).GetMetadata("RPC"))
    commas = {k: (",".join(v.split()) if k.endswith("_COEFF") else v) for k, v in md.items()}
    a, b = RpcModel.from_metadata(md, "a"), RpcModel.from_metadata(commas, "a")
    for key in ("line_num", "line_den", "samp_num", "samp_den"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


def test_raster_without_rpc_is_refused(tmp_path):
    from osgeo import gdal as g
    path = str(tmp_path / "plain.tif")
    g.GetDriverByName("GTiff").Create(path, 4, 4, 1)
    with pytest.raises(RpcError, match="carries no RPCs"):
        read_rpc(path)


def test_terms_follow_the_rpc00b_order():
    """The 20 terms of the RPC00B specification, in its order (written out
    here), for the term matrix and for the polynomial evaluation."""
    from rpcblock.core.geometry.rpc import _monomials, _poly, _terms
    rng = np.random.default_rng(3)
    L, P, H = rng.uniform(-1, 1, (3, 50))
    spec = [np.ones(50), L, P, H, L * P, L * H, P * H, L * L, P * P, H * H, P * L * H, L ** 3,
            L * P * P, L * H * H, L * L * P, P ** 3, P * H * H, L * L * H, P * P * H, H ** 3]
    T = _terms(L, P, H)
    assert T.shape == (50, 20)
    m = _monomials(L, P, H)
    for k in range(20):
        assert np.allclose(T[:, k], spec[k], rtol=1e-15, atol=1e-15), k
        if k:
            assert np.allclose(m[k], spec[k], rtol=1e-15, atol=1e-15), k
    c = rng.normal(size=20)
    assert np.allclose(_poly(c, m), T @ c, rtol=1e-12, atol=1e-12)
    c[[3, 9]] = 0.0                      # zero terms are skipped, not mis-summed
    c[[5, 12]] = 1.0                     # unit terms are summed
    assert np.allclose(_poly(c, m), T @ c, rtol=1e-12, atol=1e-12)


def test_fit_rational_recovers_a_known_rational_function():
    """Noise-free samples of num/den (den[0] = 1, small higher terms, as in
    real RPCs) on a 3D grid give back both polynomials; the ridge (1e-9 as
    the refit uses) does not bias them beyond 1e-7."""
    from rpcblock.core.geometry.rpc import _terms, fit_rational
    rng = np.random.default_rng(5)
    g = np.linspace(-1, 1, 7)
    L, P, H = (a.ravel() for a in np.meshgrid(g, g, g, indexing="ij"))
    T = _terms(L, P, H)
    num = rng.normal(0, 0.3, 20)
    den = np.r_[1.0, rng.normal(0, 0.01, 19)]
    r = (T @ num) / (T @ den)
    got_num, got_den = fit_rational(T, r, ridge=1e-9)
    assert got_den[0] == 1.0
    assert np.allclose(got_num, num, atol=1e-7) and np.allclose(got_den, den, atol=1e-7)
    assert np.max(np.abs((T @ got_num) / (T @ got_den) - r)) < 1e-9
    # A flat height range: the terms in H vanish; the fit stays finite and
    # exact on the data (the scaling of a zero column is left at 1).
    T0 = _terms(L, P, np.zeros_like(H))
    r0 = (T0 @ num) / (T0 @ den)
    n0, d0 = fit_rational(T0, r0, ridge=1e-9)
    assert np.all(np.isfinite(n0)) and np.all(np.isfinite(d0))
    assert np.max(np.abs((T0 @ n0) / (T0 @ d0) - r0)) < 1e-9


@pytest.mark.parametrize("name", ["img_01", "img_02"])
def test_crop_rpcs_evaluate_as_gdal_and_their_raster_is_inside_the_domain(name):
    """The s2p pair's crop RPCs (LINE_OFF about 19,400 for a 1,024-line
    raster: its pixels normalise to about -37 in line): image to ground at
    the terrain's heights agrees with GDAL's RPC transformer (the baseline,
    corner convention) within 1e-6 degree (0.1 m), ground to image within
    1e-6 px; every raster pixel is inside the RPC's domain by the ground
    test, a pixel whose ground position lies 2.5 longitude scales off is
    outside."""
    from helpers import shared
    path = shared("s2p_pair", name + ".tif")
    m = read_rpc(path)
    s, l = m.pixel_grid(9)
    assert np.all(np.abs((l - m.line_off) / m.line_scale) > 30)
    h = 2300.0
    ds = gdal.Open(path)
    t = gdal.Transformer(ds, None, ["METHOD=RPC", f"RPC_HEIGHT={h}",
                                    "RPC_PIXEL_ERROR_THRESHOLD=1e-9"])
    out, ok = t.TransformPoints(0, list(zip((s + 0.5).tolist(), (l + 0.5).tolist(),
                                            [0.0] * s.size)))
    out = np.array(out)
    assert all(ok)
    loc = m.localize(s, l, h)
    assert loc.converged.all()
    assert np.max(np.abs(loc.lon - out[:, 0])) < 1e-6
    assert np.max(np.abs(loc.lat - out[:, 1])) < 1e-6
    back, ok = t.TransformPoints(1, list(zip(loc.lon.tolist(), loc.lat.tolist(),
                                             [0.0] * s.size)))
    back = np.array(back)
    ps, pl = m.project(loc.lon, loc.lat, h)
    assert np.max(np.abs(back[:, 0] - 0.5 - ps)) < 1e-6
    assert np.max(np.abs(back[:, 1] - 0.5 - pl)) < 1e-6
    assert not m.pixels_outside_domain(s, l).any()
    assert not m.pixels_outside_domain(s, l, h).any()
    fs, fl = m.project(m.lon_off + 2.5 * m.lon_scale, m.lat_off, m.height_off)
    assert m.pixels_outside_domain([float(fs)], [float(fl)])[0]
