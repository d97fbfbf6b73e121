"""Check-point accuracy and residual statistics against independent
references: GDAL's OSR for the UTM coordinates, explicit loops for the
per-image and per-point RMS, and the vendor RPC inverted numerically for the
ground shift of a bias correction."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import shared
from osgeo import osr
from rpcblock.core.data.block import Role
from rpcblock.core.geometry.rpcformats import read_rpc
from rpcblock.core.products.accuracy import (check_accuracy, differences, ground_shift,
                                             per_image_rms, per_point_rms, utm_epsg)


@pytest.mark.parametrize("lon, lat, epsg", [
    (2.35, 48.85, 32631),       # zone 31 north (0-6 E)
    (0.0, 10.0, 32631),         # a zone's western edge belongs to it
    (-0.001, 10.0, 32630),
    (5.999, -33.9, 32731),      # south
    (6.0, -33.9, 32732),
    (-180.0, 0.0, 32601),       # first zone; the equator is north
    (179.99, -0.001, 32760),    # last zone, south
    (180.0, 1.0, 32601),        # the antimeridian wraps to zone 1
])
def test_utm_zone(lon, lat, epsg):
    assert utm_epsg(lon, lat) == epsg


def _osr_utm(epsg, lon, lat):
    """Easting, northing (metres) through GDAL's OSR, not pyproj."""
    src, dst = osr.SpatialReference(), osr.SpatialReference()
    src.ImportFromEPSG(4326)
    dst.ImportFromEPSG(epsg)
    for s in (src, dst):
        s.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    t = osr.CoordinateTransformation(src, dst)
    out = np.array(t.TransformPoints(np.stack([lon, lat], axis=1).tolist()))
    return out[:, 0], out[:, 1]


def test_differences_are_adjusted_minus_surveyed_in_utm_metres(rng):
    """Signed differences (adjusted minus surveyed: a point moved east has
    dx > 0), their RMS and maxima, against OSR's projection of the same
    points; heights are differenced as they are."""
    n = 40
    ref_lon = 17.1 + rng.uniform(-0.05, 0.05, n)
    ref_lat = -22.6 + rng.uniform(-0.05, 0.05, n)
    ref_h = rng.uniform(900.0, 1200.0, n)
    lon = ref_lon + rng.normal(0, 2e-5, n)
    lat = ref_lat + rng.normal(0, 2e-5, n)
    h = ref_h + rng.normal(0, 3.0, n)
    ids = np.array([f"C{i}" for i in range(n)])
    a = differences(ids, lon, lat, h, ref_lon, ref_lat, ref_h)
    assert a.epsg == 32733 and a.n == n
    x, y = _osr_utm(a.epsg, lon, lat)
    xr, yr = _osr_utm(a.epsg, ref_lon, ref_lat)
    dx, dy, dh = x - xr, y - yr, h - ref_h
    assert np.allclose(a.dx, dx, atol=1e-6) and np.allclose(a.dy, dy, atol=1e-6)
    assert np.array_equal(a.dh, dh)
    # 2e-5 degrees is about 2 m, far above the tolerance: a flipped sign fails.
    assert np.sqrt(np.mean(dx ** 2)) > 1.0 and np.sqrt(np.mean(dy ** 2)) > 1.0
    plane = np.hypot(dx, dy)
    want = dict(rms_x=np.sqrt(np.mean(dx ** 2)), rms_y=np.sqrt(np.mean(dy ** 2)),
                rms_plane=np.sqrt(np.mean(plane ** 2)), rms_z=np.sqrt(np.mean(dh ** 2)),
                max_x=np.max(np.abs(dx)), max_y=np.max(np.abs(dy)),
                max_plane=np.max(plane), max_z=np.max(np.abs(dh)))
    got = a.as_dict()
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-9), key
    assert got["n_check"] == n and got["epsg"] == 32733
    assert list(a.point_ids) == list(ids)


def test_differences_in_a_given_zone_and_without_points():
    """An explicit zone is used as given (a block across a zone edge keeps
    one); no check points give NaN figures, not an error."""
    a = differences(["A"], [6.001], [45.0], [10.0], [6.0], [45.0], [12.0], epsg=32631)
    x, y = _osr_utm(32631, np.array([6.001, 6.0]), np.array([45.0, 45.0]))
    assert a.epsg == 32631 and a.dx[0] == pytest.approx(x[0] - x[1], abs=1e-6)
    assert a.dy[0] == pytest.approx(y[0] - y[1], abs=1e-6) and a.dh[0] == -2.0
    e = differences([], [], [], [], [], [], [])
    assert e.n == 0 and e.epsg == 32631
    assert all(np.isnan(v) for k, v in e.as_dict().items() if k not in ("n_check", "epsg"))


def test_check_accuracy_takes_the_check_points_only():
    role = np.array([Role.CONTROL, Role.CHECK, Role.TIE, Role.CHECK])
    survey = np.array([[10.0, 50.0, 100.0], [10.001, 50.0, 110.0],
                       [10.002, 50.0, 120.0], [10.003, 50.0, 130.0]])
    problem = SimpleNamespace(role=role, survey=survey,
                              point_ids=np.array(["g", "c1", "t", "c2"]))
    state = SimpleNamespace(lon=survey[:, 0] + 1e-5, lat=survey[:, 1].copy(),
                            h=survey[:, 2] + np.array([9.0, 1.0, 9.0, -3.0]))
    a = check_accuracy(problem, state)
    assert list(a.point_ids) == ["c1", "c2"]
    assert np.array_equal(a.dh, [1.0, -3.0])
    assert np.all(a.dx > 0.5) and a.rms_z == pytest.approx(np.sqrt(5.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.rms_z = 0.0                       # results are values, shared by the report


def _obs_problem(rng, n_images=4, n_points=7, n_obs=30):
    """Images 0 and 1 with many measurements, image 2 with one, image 3
    with none; point 0 with one measurement, the others with several."""
    img = rng.integers(0, 2, n_obs)
    img[5] = 2
    pt = rng.integers(1, n_points, n_obs)
    pt[1:n_points] = np.arange(1, n_points)
    pt[0] = 0
    return SimpleNamespace(obs_image=img, obs_point=pt, n_obs=n_obs, n_images=n_images,
                           n_points=n_points)


def test_per_image_and_per_point_rms_against_loops(rng):
    """RMS over sample and line together, per image (all or masked
    measurements) and per point; an image without measurements has count 0
    and RMS 0."""
    prob = _obs_problem(rng)
    r = rng.normal(0, 0.4, (prob.n_obs, 2))
    mask = rng.random(prob.n_obs) < 0.6
    for m in (None, mask):
        keep = np.ones(prob.n_obs, bool) if m is None else m
        rms, n = per_image_rms(prob, r, m)
        for j in range(prob.n_images):
            sel = keep & (prob.obs_image == j)
            assert n[j] == sel.sum()
            want = np.sqrt(np.mean(r[sel] ** 2)) if sel.any() else 0.0
            assert rms[j] == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert n[-1] == 0 and per_image_rms(prob, r)[1][2] == 1
    pr = per_point_rms(prob, r)
    assert np.sum(prob.obs_point == 0) == 1
    for i in range(prob.n_points):
        sel = prob.obs_point == i
        assert pr[i] == pytest.approx(np.sqrt(np.mean(r[sel] ** 2)), rel=1e-12)


def test_ground_shift_against_the_inverted_rpc():
    """A bias correction moves the image of a ground point; the shift is the
    offset (east, north metres) to the ground point at the same height that
    the vendor's RPC images where the corrected model images the first one:
    RPC(g + shift) = RPC(g) - correction(RPC(g)). Found here by Newton
    iterations on a numerical Jacobian of the real Pléiades RPC. A 0.8 px
    correction at 0.7 m GSD is about half a metre; the first-order formula
    must agree to a millimetre."""
    from rpcblock.core.geometry.geodesy import metres_per_degree
    rpc = read_rpc(shared("shareloc", "phr_ventoux_2013",
                          "RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML"))
    lon = rpc.lon_off + np.array([-0.3, 0.0, 0.4]) * abs(rpc.lon_scale)
    lat = rpc.lat_off + np.array([0.2, 0.0, -0.5]) * abs(rpc.lat_scale)
    h = np.full(3, rpc.height_off)
    e = np.array([0.8, 2e-5, -1e-5, -0.5, 1e-5, 3e-5])
    got = ground_shift(rpc, e, lon, lat, h)
    s, l = rpc.project(lon, lat, h)
    target = np.stack([s - (e[0] + e[1] * s + e[2] * l), l - (e[3] + e[4] * s + e[5] * l)], 1)
    mx, my = metres_per_degree(lat)
    g = np.stack([lon, lat], axis=1)
    step = 1e-6
    for _ in range(5):
        f = np.stack(rpc.project(g[:, 0], g[:, 1], h), axis=1) - target
        J = np.empty((3, 2, 2))
        for k in range(2):
            d = np.zeros(2)
            d[k] = step
            fp = np.stack(rpc.project(g[:, 0] + d[0], g[:, 1] + d[1], h), axis=1)
            fm = np.stack(rpc.project(g[:, 0] - d[0], g[:, 1] - d[1], h), axis=1)
            J[:, :, k] = (fp - fm) / (2 * step)
        g = g - np.linalg.solve(J, f[:, :, None])[:, :, 0]
    want = np.stack([(g[:, 0] - lon) * mx, (g[:, 1] - lat) * my], axis=1)
    assert np.all(np.hypot(want[:, 0], want[:, 1]) > 0.3)
    assert np.allclose(got, want, atol=1e-3), got - want


@pytest.mark.parametrize("shape", [(), (1,), (1, 1), (3,), (2, 3)])
def test_transforms_keep_array_shapes_one_point_included(shape):
    """UTM coordinates through ``transform_arrays`` equal GDAL's OSR point by
    point and keep the input's shape: pyproj 3.7 turns a one-element array
    into Python floats (with numpy 2's deprecation warning on the way)."""
    import warnings

    from pyproj import Transformer
    from rpcblock.core.geometry.geodesy import transform_arrays

    rng = np.random.default_rng(3)
    lon = rng.uniform(2.0, 4.0, shape)
    lat = rng.uniform(40.0, 50.0, shape)
    t = Transformer.from_crs(4326, 32631, always_xy=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        x, y = transform_arrays(t, lon, lat)
    assert isinstance(x, np.ndarray) and x.shape == shape and y.shape == shape
    src, dst = osr.SpatialReference(), osr.SpatialReference()
    src.ImportFromEPSG(4326)
    dst.ImportFromEPSG(32631)
    src.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    ct = osr.CoordinateTransformation(src, dst)
    for k in np.ndindex(shape):
        ex, ey, _ = ct.TransformPoint(float(lon[k]), float(lat[k]))
        assert abs(x[k] - ex) < 1e-6 and abs(y[k] - ey) < 1e-6


def test_transforms_survive_a_one_point_fast_path():
    """The pyproj 3.7 behaviour itself, on any pyproj: a transformer that
    takes a one-element input for a point and returns Python floats still
    gives arrays of the input's shape, equal to the plain transform."""
    from pyproj import Transformer
    from rpcblock.core.geometry.geodesy import transform_arrays

    real = Transformer.from_crs(4326, 32631, always_xy=True)

    class OnePointFirst:
        def transform(self, *coords):
            if all(np.size(c) == 1 for c in coords):
                return tuple(float(v) for v in real.transform(*(float(np.ravel(c)[0])
                                                                for c in coords)))
            return real.transform(*coords)

    for shape in [(1,), (1, 1), (2,)]:
        lon, lat = np.full(shape, 3.0), np.full(shape, 45.0)
        x, y = transform_arrays(OnePointFirst(), lon, lat)
        ex, ey = real.transform(3.0, 45.0)
        assert x.shape == y.shape == shape
        assert np.allclose(x, ex, atol=1e-6) and np.allclose(y, ey, atol=1e-6)


def test_a_point_off_the_dem_whose_rays_are_parallel_is_not_located(tmp_path):
    """Two images with the same QuickBird-2 RPC (the second 3 px off): a
    check point seen in both where the DEM has no height has parallel rays
    (0 degrees) and is not located, though the adaptive method's kernel
    counts its height as from the rays; the points on the DEM are located."""
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.adjust.result import height_source
    from rpcblock.core.data.block import build_problem
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    from rpcblock.core.products.accuracy import not_located
    rpc = read_rpc(shared("gdal_autotest", "gcore", "rpc.vrt"))
    models = {"a": rpc, "b": dataclasses.replace(rpc, image_id="b")}
    corners = rpc.localize([0, 1999, 1999, 0], [0, 0, 1999, 1999], 100.0)
    lo0, la1 = corners.lon.min() - 0.002, corners.lat.max() + 0.002
    step = (corners.lon.max() + 0.002 - lo0) / 40
    z = np.full((40, 40), 100.0)
    z[:10, 30:] = np.nan                                    # no cover north-east
    path = str(tmp_path / "dem.tif")
    write_geotiff(path, z, (lo0, step, 0.0, la1, 0.0, -(la1 - corners.lat.min() + 0.002) / 40))
    dem = Dem.open(path)
    rng = np.random.default_rng(5)
    s, l = rng.uniform(200, 1000, 12), rng.uniform(1000, 1800, 12)
    off_lon, off_lat = lo0 + 35.5 * step, la1 - 0.1 * (la1 - corners.lat.min())
    so, lo_ = rpc.project(off_lon, off_lat, 100.0)
    s, l = np.r_[s, so], np.r_[l, lo_]
    ids = [f"T{k}" for k in range(12)] + ["C"]
    meas = Measurements(np.array(ids * 2), np.array(["a"] * 13 + ["b"] * 13),
                        np.r_[s, s + 3.0], np.r_[l, l], np.arange(1, 27))
    problem = build_problem(models, meas, {}, {"C": (off_lon, off_lat, 100.0)},
                            allow_outside=True)
    result = adaptive_adjustment(problem, dem)
    lost = not_located(problem, result, dem)
    k = int(np.nonzero(problem.point_ids == "C")[0][0])
    assert lost[k] and lost.sum() == 1
    assert height_source(problem, result)[k] == "rays"
