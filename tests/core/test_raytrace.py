"""Ray tracing onto DEMs against GDAL's RPC_DEM transformer, on every real RPC
file in ../shared/data (with a synthetic DEM over its footprint) and on the real
DEMs that come with RPCs there."""

import numpy as np
import pytest
from osgeo import gdal
from rpcblock.core.geometry.dem import Dem, write_geotiff
from rpcblock.core.geometry.raytrace import RayTraceSettings, TraceStatus, trace, trace_points
from rpcblock.core.geometry.rpcformats import read_rpc

gdal.UseExceptions()


def _synthetic_dem(path, m, relief):
    """A smooth DEM (EPSG:4326, ellipsoidal) over the RPC's ground domain."""
    lon0, lon1 = m.lon_off - 1.2 * abs(m.lon_scale), m.lon_off + 1.2 * abs(m.lon_scale)
    lat0, lat1 = m.lat_off - 1.2 * abs(m.lat_scale), m.lat_off + 1.2 * abs(m.lat_scale)
    n = 160
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = m.height_off + relief * (np.sin(2 * np.pi * (1.3 * X + 0.2)) * np.cos(2 * np.pi * 0.9 * Y)
                                 + 0.3 * np.sin(2 * np.pi * 3.1 * (X + Y)))
    gt = (lon0, (lon1 - lon0) / n, 0, lat1, 0, -(lat1 - lat0) / n)
    write_geotiff(path, z, gt)
    return path


def _gdal_trace(raster, dem_path, s, l):
    t = gdal.Transformer(gdal.Open(raster), None, [
        "METHOD=RPC", f"RPC_DEM={dem_path}", "RPC_DEMINTERPOLATION=bilinear",
        "RPC_PIXEL_ERROR_THRESHOLD=1e-6", "RPC_MAX_ITERATIONS=100"])
    # GDAL pixels are the RPC's plus 0.5.
    out, ok = t.TransformPoints(0, list(zip((s + 0.5).tolist(), (l + 0.5).tolist(), [0.0] * s.size)))
    out = np.array(out)
    return out[:, 0], out[:, 1], np.array(ok, dtype=bool)


def _pixel_distance(m, lon_a, lat_a, lon_b, lat_b, h):
    """Distance between two ground points expressed in image pixels."""
    _, _, J = m.project_with_partials(lon_a, lat_a, h)
    d = np.stack([lon_b - lon_a, lat_b - lat_a], axis=1)
    px = np.einsum("nij,nj->ni", J[:, :, :2], d)
    return np.hypot(px[:, 0], px[:, 1])


def _image_points_on_dem(m, dem, n, rng):
    """Image points (RPC pixels) of random ground points on the DEM inside the
    image footprint (image domain localised at HEIGHT_OFF)."""
    cs = m.samp_off + np.array([-1, 1, 1, -1, 0]) * abs(m.samp_scale)
    cl = m.line_off + np.array([-1, -1, 1, 1, 0]) * abs(m.line_scale)
    foot = m.localize(cs, cl, m.height_off)
    lon0, lat0, lon1, lat1 = dem.bounds_lonlat
    lon0, lon1 = max(lon0, foot.lon.min()), min(lon1, foot.lon.max())
    lat0, lat1 = max(lat0, foot.lat.min()), min(lat1, foot.lat.max())
    lon = lon0 + rng.uniform(0.05, 0.95, n) * (lon1 - lon0)
    lat = lat0 + rng.uniform(0.05, 0.95, n) * (lat1 - lat0)
    return m.project(lon, lat, dem.sample(lon, lat))


def _compare(raster, dem_path, n=400, seed=3):
    m = read_rpc(raster)
    rng = np.random.default_rng(seed)
    dem = Dem.open(dem_path)
    s, l = _image_points_on_dem(m, dem, n, rng)
    r = trace(m, s, l, dem, RayTraceSettings(height_tolerance=1e-4, pixel_tolerance=1e-6))
    glon, glat, gok = _gdal_trace(raster, dem_path, s, l)
    both = r.ok & gok
    d = _pixel_distance(m, r.lon[both], r.lat[both], glon[both], glat[both], r.h[both])
    # Our intersection really is on the ray and on the DEM.
    ps, pl = m.project(r.lon[r.ok], r.lat[r.ok], r.h[r.ok])
    assert np.abs(ps - s[r.ok]).max() < 1e-5 and np.abs(pl - l[r.ok]).max() < 1e-5
    assert np.abs(dem.sample(r.lon[r.ok], r.lat[r.ok]) - r.h[r.ok]).max() < 1e-3
    return d, both, r, gok


def test_raytrace_matches_gdal_on_every_rpc_file(rpc_rasters, tmp_path):
    worst = {}
    for label, raster in rpc_rasters.items():
        m = read_rpc(raster)
        if m.width is not None and m.width <= 1:
            continue  # rpc_5395.vrt is a 1x1 image: its domain is what GDAL's test needs
        # Relief small against the ground extent, so that every ray meets the
        # terrain once and GDAL and we must find the same intersection.
        extent_m = 111_000.0 * min(abs(m.lat_scale), abs(m.lon_scale))
        relief = min(0.2 * abs(m.height_scale), 300.0, 0.02 * extent_m)
        dem_path = _synthetic_dem(str(tmp_path / f"{label}_dem.tif"), m, relief)
        d, both, r, gok = _compare(raster, dem_path)
        assert both.sum() > 0.9 * both.size, (label, r.status, gok.sum())
        worst[label] = float(d.max())
    bad = {k: v for k, v in worst.items() if v > 0.01}
    assert not bad, bad
    assert len(worst) >= 20


@pytest.mark.parametrize("label,dem_rel", [
    ("oracle_test_transformer_13", "gcore/transformer_13_dem.tif"),
    ("oracle_test_gdalwarp_lib_128", "utilities/test_gdalwarp_lib_128_dem.tif"),
])
def test_raytrace_matches_gdal_on_real_dems(rpc_rasters, label, dem_rel):
    from helpers import shared
    d, both, r, _ = _compare(rpc_rasters[label], shared("gdal_autotest", dem_rel))
    assert both.sum() > 50
    assert d.max() < 0.01


def test_oscillating_case_is_solved_by_bracketing(rpc_rasters):
    """GDAL's test_transformer_14: a DEM on which the plain fixed-point iteration
    oscillates. We must still land on a true ray/DEM intersection."""
    from helpers import shared
    raster = rpc_rasters["oracle_test_transformer_14"]
    m = read_rpc(raster)
    dem = Dem.open(shared("gdal_autotest", "gcore/transformer_14_dem.tif"))
    rng = np.random.default_rng(5)
    s, l = _image_points_on_dem(m, dem, 2000, rng)
    s = np.r_[s, 0.0, 2 * m.samp_off]   # two rays far off the DEM
    l = np.r_[l, 0.0, 2 * m.line_off]
    r = trace(m, s, l, dem)
    ok = r.ok
    assert ok.sum() > 1900 and r.bracketed.sum() > 0
    assert not ok[-2:].any()
    # An oscillating or diverging point leaves the iteration for the scan
    # as soon as its residual stops shrinking: within 7 iterations here
    # (measured; the limit is 20), and no point takes more than 11.
    assert r.iterations[r.bracketed].max() <= 7 and r.iterations.max() <= 11
    ps, pl = m.project(r.lon[ok], r.lat[ok], r.h[ok])
    assert np.abs(ps - s[ok]).max() < 1e-4 and np.abs(pl - l[ok]).max() < 1e-4
    assert np.abs(dem.sample(r.lon[ok], r.lat[ok]) - r.h[ok]).max() < 0.05
    # Points whose ray misses the DEM carry NaN coordinates and a status.
    assert np.all(np.isnan(r.lon[~ok]))
    assert set(np.unique(r.status[~ok])) <= {TraceStatus.OFF_DEM, TraceStatus.NOT_CONVERGED}


def test_bracketing_finds_first_intersection(tmp_path, rpc_rasters):
    """A wall-like DEM forces the bracketing search; the result must be the
    visible (highest) intersection along the ray."""
    m = read_rpc(rpc_rasters["qb_vrt"])
    path = _synthetic_dem(str(tmp_path / "steep.tif"), m, 0.0)
    ds = gdal.Open(path, gdal.GA_Update)
    z = ds.GetRasterBand(1).ReadAsArray().astype(float)
    cols = np.arange(z.shape[1])
    z[:] = m.height_off + 400.0 * ((cols // 3) % 2)  # 400 m steps every 3 cells
    ds.GetRasterBand(1).WriteArray(z)
    ds = None
    dem = Dem.open(path)
    rng = np.random.default_rng(1)
    s = m.samp_off + rng.uniform(-0.5, 0.5, 300) * m.samp_scale
    l = m.line_off + rng.uniform(-0.5, 0.5, 300) * m.line_scale
    r = trace(m, s, l, dem)
    ok = r.ok
    assert ok.mean() > 0.9
    # Between the found height and the top of the DEM the ray stays above terrain.
    for frac in (0.25, 0.5, 0.75):
        hh = r.h[ok] + frac * (dem.h_max + 1 - r.h[ok])
        loc = m.localize(s[ok], l[ok], hh)
        assert np.all(dem.sample(loc.lon, loc.lat) <= hh + 1e-6)


def test_off_dem_points_are_reported(tmp_path, rpc_rasters):
    m = read_rpc(rpc_rasters["qb_vrt"])
    path = str(tmp_path / "small.tif")
    write_geotiff(path, np.full((10, 10), 100.0),
                  (m.lon_off - 0.001, 0.0002, 0, m.lat_off + 0.001, 0, -0.0002))
    dem = Dem.open(path)
    s = np.array([m.samp_off, m.samp_off + 0.9 * m.samp_scale])
    l = np.array([m.line_off, m.line_off + 0.9 * m.line_scale])
    r = trace(m, s, l, dem)
    assert r.status[1] == TraceStatus.OFF_DEM and np.isnan(r.lon[1])


def test_points_average_over_images(tmp_path, rpc_rasters):
    m = read_rpc(rpc_rasters["wv3_rpb"])
    path = _synthetic_dem(str(tmp_path / "d.tif"), m, 20.0)
    dem = Dem.open(path)
    # The same ground points seen by two "images" with the same RPC, one
    # measured 2 pixels off in sample: the mean lies between.
    s = m.samp_off + np.array([-100.0, 50.0])
    l = m.line_off + np.array([30.0, -40.0])
    models = {"a": m, "b": m}
    seen = []
    est = trace_points(models, ["p1", "p2", "p1", "p2"], ["a", "a", "b", "b"],
                       np.r_[s, s + 2.0], np.r_[l, l + 1.5], dem,
                       progress=lambda f: seen.append(f) and False)
    assert seen == [0.5, 1.0]                       # once per image
    assert list(est.point_id) == ["p1", "p2"]
    assert list(est.n_images) == [2, 2]
    ra = trace(m, s, l, dem)
    rb = trace(m, s + 2.0, l + 1.5, dem)
    assert np.allclose(est.lon, 0.5 * (ra.lon + rb.lon))
    from rpcblock.core.geometry.geodesy import metres_per_degree
    mx, my = metres_per_degree(ra.lat)
    half = 0.5 * np.hypot((ra.lon - rb.lon) * mx, (ra.lat - rb.lat) * my)
    assert np.allclose(est.spread, half, rtol=1e-3)
    assert np.all(half > 0.5)  # 2 multispectral pixels of WorldView-3 are metres
    assert np.allclose(est.h, dem.sample(est.lon, est.lat))


def test_raytrace_matches_gdal_on_a_projected_dem(rpc_rasters, tmp_path):
    """The QuickBird RPC over a smooth DEM in UTM 52N (EPSG:32652), as in GDAL's
    own oracle cases: sampling in the DEM's CRS agrees with GDAL's RPC_DEM."""
    from pyproj import Transformer
    raster = rpc_rasters["qb_vrt"]
    m = read_rpc(raster)
    t = Transformer.from_crs(4326, 32652, always_xy=True)
    x0, y0 = t.transform(m.lon_off - 1.1 * m.lon_scale, m.lat_off - 1.1 * m.lat_scale)
    x1, y1 = t.transform(m.lon_off + 1.1 * m.lon_scale, m.lat_off + 1.1 * m.lat_scale)
    n = 200
    cell = max(x1 - x0, y1 - y0) / n
    X = (np.arange(n) + 0.5) / n
    XX, YY = np.meshgrid(X, X)
    z = m.height_off + 40 * np.sin(2 * np.pi * 1.7 * XX) * np.cos(2 * np.pi * 1.2 * YY)
    path = str(tmp_path / "utm_dem.tif")
    write_geotiff(path, z, (x0, cell, 0, y0 + n * cell, 0, -cell), epsg=32652)
    d, both, r, _ = _compare(raster, path)
    assert both.sum() > 300 and d.max() < 0.01


@pytest.mark.parametrize("label", ["qb_vrt", "wv3_rpb"])
def test_traced_points_lie_on_the_ray_and_on_the_dem(rpc_rasters, tmp_path, label):
    """Each traced point projects onto its measurement within the pixel
    tolerance (1e-4 px) and its height is the DEM's there; the affine start
    is pixels from the ray (QuickBird 16 px, WorldView-3 0.2 px measured),
    and the slope-aware Newton steps converge in 3 or 4 iterations (QuickBird
    487 and 12 of 500 points, WorldView-3 279 and 221), without the
    bracketing fallback: a wrong step still converges, but slower."""
    from rpcblock.core.geometry.raytrace import _affine_start
    m = read_rpc(rpc_rasters[label])
    dem = Dem.open(_synthetic_dem(str(tmp_path / "dem.tif"), m, 300.0))
    rng = np.random.default_rng(1)
    s = m.samp_off + rng.uniform(-0.9, 0.9, 500) * m.samp_scale
    l = m.line_off + rng.uniform(-0.9, 0.9, 500) * m.line_scale
    settings = RayTraceSettings()
    r = trace(m, s, l, dem, settings)
    assert r.ok.all() and not r.bracketed.any() and not r.outside_domain.any()
    ps, pl = m.project(r.lon, r.lat, r.h)
    assert np.max(np.hypot(ps - s, pl - l)) < settings.pixel_tolerance
    assert np.max(np.abs(dem.sample(r.lon, r.lat) - r.h)) < 1e-6
    assert r.iterations.max() <= 4
    lon0, lat0, ok0 = _affine_start(m, s, l)
    s0, l0 = m.project(lon0, lat0, np.full(s.size, m.height_off))
    assert ok0.all() and np.max(np.hypot(s0 - s, l0 - l)) < {"qb_vrt": 20.0, "wv3_rpb": 0.5}[label]
    # The start is the affine fit, not the per-point localisation it falls
    # back to when the grid cannot be localised (which is not affine).
    X = np.stack([np.ones_like(s), s, l], axis=1)
    for v in (lon0, lat0):
        coef = np.linalg.lstsq(X, v, rcond=None)[0]
        assert np.max(np.abs(X @ coef - v)) < 1e-10
    fallback = m.localize(s, l, m.height_off, tol=1e-2)
    coef = np.linalg.lstsq(X, fallback.lon, rcond=None)[0]
    assert np.max(np.abs(X @ coef - fallback.lon)) > 1e-9          # the check can tell


def test_points_far_outside_the_rpc_domain_are_flagged(rpc_rasters, tmp_path):
    """An intersection beyond 1.5 in normalised coordinates (an extrapolated
    model) is traced but flagged; one inside is not."""
    m = read_rpc(rpc_rasters["qb_vrt"])
    path = str(tmp_path / "wide.tif")
    lon0, lat1 = m.lon_off - 3 * abs(m.lon_scale), m.lat_off + 3 * abs(m.lat_scale)
    step = 6 * abs(m.lon_scale) / 200
    write_geotiff(path, np.full((200, 200), m.height_off), (lon0, step, 0, lat1, 0,
                                                             -6 * abs(m.lat_scale) / 200))
    s = np.array([m.samp_off, m.samp_off + 1.8 * m.samp_scale])
    l = np.array([m.line_off, m.line_off])
    r = trace(m, s, l, Dem.open(path))
    assert r.ok.all()
    assert m.domain_excess(r.lon[1], r.lat[1], r.h[1]) > 1.5
    assert r.outside_domain.tolist() == [False, True]


def test_points_of_unknown_images_and_cancellation_are_named(tmp_path, rpc_rasters):
    from rpcblock.core.errors import CancelledError, MeasurementError
    m = read_rpc(rpc_rasters["wv3_rpb"])
    dem = Dem.open(_synthetic_dem(str(tmp_path / "d.tif"), m, 20.0))
    s, l = np.array([m.samp_off] * 3), np.array([m.line_off] * 3)
    with pytest.raises(MeasurementError, match=r"^Measurements refer to image\(s\) x, y that "
                                               r"were not given as input rasters\.$"):
        trace_points({"a": m}, ["p", "p", "q"], ["a", "x", "y"], s, l, dem)
    with pytest.raises(CancelledError, match=r"^Ray tracing cancelled\.$"):
        trace_points({"a": m, "b": m}, ["p", "p", "q"], ["a", "b", "a"], s, l, dem,
                     progress=lambda f: True)
