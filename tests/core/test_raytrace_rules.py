"""The ray tracing's rules, fast, on GDAL's real QuickBird RPC over DEMs made
in memory: the iteration limit and what happens at it, the bracketing
search on its own (its precision and a DEM without relief), the affine start
and its fallback, and the per-point spread."""

from dataclasses import replace

import numpy as np
import pytest
import rpcblock.core.geometry.raytrace as rt
from helpers import shared
from rpcblock.core.geometry.dem import Dem
from rpcblock.core.geometry.raytrace import (PointEstimate, RayTraceSettings, TraceStatus, trace,
                                             trace_points)
from rpcblock.core.geometry.rpcformats import read_rpc


@pytest.fixture(scope="module")
def qb():
    return read_rpc(shared("gdal_autotest", "gcore", "rpc.vrt"))


def _dem(m, relief, n=200):
    """Heights (metres above the ellipsoid) over the RPC's ground domain:
    HEIGHT_OFF plus smooth hills of amplitude ``relief`` (0: flat)."""
    lon0, lon1 = m.lon_off - 1.2 * abs(m.lon_scale), m.lon_off + 1.2 * abs(m.lon_scale)
    lat0, lat1 = m.lat_off - 1.2 * abs(m.lat_scale), m.lat_off + 1.2 * abs(m.lat_scale)
    x = np.linspace(0, 1, n)
    X, Y = np.meshgrid(x, x)
    z = m.height_off + 20.0 + relief * np.sin(2 * np.pi * (2.3 * X + 0.2)) * np.cos(5.1 * Y)
    return Dem(heights=z, geotransform=(lon0, (lon1 - lon0) / n, 0, lat1, 0, -(lat1 - lat0) / n),
               crs_wkt="")


def _pixels(m, n=300, seed=1):
    rng = np.random.default_rng(seed)
    return (m.samp_off + rng.uniform(-0.9, 0.9, n) * abs(m.samp_scale),
            m.line_off + rng.uniform(-0.9, 0.9, n) * abs(m.line_scale))


def _on_ray_and_dem(m, dem, r, s, l, gap):
    ok = r.ok
    ps, pl = m.project(r.lon[ok], r.lat[ok], r.h[ok])
    assert np.max(np.hypot(ps - s[ok], pl - l[ok])) < 1e-4
    assert np.max(np.abs(dem.sample(r.lon[ok], r.lat[ok]) - r.h[ok])) < gap


def test_the_defaults_are_those_documented():
    s = RayTraceSettings()
    assert (s.height_tolerance, s.pixel_tolerance, s.max_iterations, s.scan_levels,
            s.chunk) == (0.01, 1e-4, 20, 64, 32768)
    est = PointEstimate(*([np.zeros(0)] * 6), per_measurement=None)
    assert est.notes == ()


def test_the_iteration_limit_hands_the_rest_to_the_scan(qb):
    """With a limit of the iterations the slowest point needs, no point is
    bracketed; one less, and exactly those points go to the scan, which
    still finds their intersection."""
    dem = _dem(qb, 150.0)
    s, l = _pixels(qb)
    free = trace(qb, s, l, dem)
    assert np.all(free.ok) and not free.bracketed.any()
    need = int(free.iterations.max())
    assert need >= 3 and np.any(free.iterations < need)
    enough = trace(qb, s, l, dem, RayTraceSettings(max_iterations=need))
    assert np.all(enough.ok) and not enough.bracketed.any()
    assert np.array_equal(enough.iterations, free.iterations)
    short = trace(qb, s, l, dem, RayTraceSettings(max_iterations=need - 1))
    slow = free.iterations == need
    assert np.array_equal(short.bracketed, slow)
    assert np.all(short.ok) and np.all(short.iterations[slow] == need - 1)
    _on_ray_and_dem(qb, dem, short, s, l, 1e-3)
    assert np.allclose(short.h, free.h, atol=2e-2)


def test_a_single_point_is_iterated(qb):
    dem = _dem(qb, 150.0)
    s, l = _pixels(qb, 1)
    r = trace(qb, s, l, dem)
    assert r.ok[0] and not r.bracketed[0] and r.iterations[0] >= 2


@pytest.mark.parametrize("relief", [0.0, 150.0])
def test_the_scan_alone_finds_the_intersection_to_a_tenth_of_the_tolerance(qb, relief):
    """No iteration at all (limit 0): every point is bracketed, reported with
    0 iterations, and its height is within a tenth of the height tolerance
    of the DEM's; on a DEM without relief the scan's margins (1 m above the
    highest and below the lowest height) are all that bracket it."""
    dem = _dem(qb, relief)
    assert (dem.h_max - dem.h_min == 0.0) == (relief == 0.0)
    s, l = _pixels(qb)
    settings = RayTraceSettings(max_iterations=0)
    r = trace(qb, s, l, dem, settings)
    assert np.all(r.ok) and np.all(r.bracketed) and np.all(r.iterations == 0)
    _on_ray_and_dem(qb, dem, r, s, l, 0.1 * settings.height_tolerance)
    ref = trace(qb, s, l, dem, RayTraceSettings(height_tolerance=1e-5, pixel_tolerance=1e-7))
    assert np.max(np.abs(r.h - ref.h)) < 0.1 * settings.height_tolerance


class _Failing:
    """An RPC whose localisation of the affine start's 3 x 3 grid (row by
    row) converges at the grid points ``kept`` only; it counts
    localisations."""

    def __init__(self, rpc, kept, lost=()):
        self.rpc, self.kept, self.lost, self.calls = rpc, list(kept), list(lost), 0

    def __getattr__(self, name):
        return getattr(self.rpc, name)

    def localize(self, sample, line, h, **kw):
        self.calls += 1
        loc = self.rpc.localize(sample, line, h, **kw)
        if self.calls == 1:
            conv = np.zeros(loc.converged.size, bool)
            conv[self.kept] = loc.converged[self.kept]
            loc = replace(loc, converged=conv)
        elif self.calls == 2 and self.lost:
            # The per-point start: the points ``lost`` fail.
            conv = loc.converged.copy()
            conv[self.lost] = False
            loc = replace(loc, converged=conv)
        return loc


def _start_error(m, s, l, lon, lat):
    ps, pl = m.project(lon, lat, np.full(lon.size, m.height_off))
    return np.hypot(ps - s, pl - l)


def test_the_affine_start_is_a_few_pixels_from_the_ray(qb):
    s, l = _pixels(qb)
    probe = _Failing(qb, range(9))
    lon, lat, ok = rt._affine_start(probe, s, l)
    assert probe.calls == 1 and np.all(ok)
    # Measured: 16 px at most on this QuickBird scene (a plane through a
    # 3 x 3 grid over the whole RPC domain).
    err = _start_error(qb, s, l, lon, lat)
    assert 0.1 < np.max(err) < 30.0


@pytest.mark.parametrize("kept, per_point", [
    ((0, 1, 3), False), ((0, 4, 8), True), ((0, 1, 2), True), ((4, 8), True), ((), True)])
def test_the_start_localises_every_point_when_the_grid_fails(qb, kept, per_point):
    """Three converged grid points off one line still make the affine fit
    (one localisation call, the grid's); on one line (a row, a diagonal) or
    fewer than three, every point is localised at HEIGHT_OFF, to 0.01 px."""
    s, l = _pixels(qb)
    probe = _Failing(qb, kept)
    lon, lat, ok = rt._affine_start(probe, s, l)
    err = _start_error(qb, s, l, lon, lat)
    assert probe.calls == (2 if per_point else 1) and np.all(ok)
    if per_point:
        assert np.max(err) < 0.02
    else:
        assert 0.1 < np.max(err) < 100.0


def test_points_without_a_start_go_to_the_scan(qb):
    """A point the start cannot localise is not iterated from the failed
    position: the scan finds it; the others iterate as usual."""
    dem = _dem(qb, 150.0)
    s, l = _pixels(qb, 20)
    r = trace(_Failing(qb, (), lost=[3, 7]), s, l, dem)
    assert np.all(r.ok)
    assert r.bracketed.tolist() == [k in (3, 7) for k in range(20)]
    assert np.all(r.iterations[[3, 7]] == 0)
    _on_ray_and_dem(qb, dem, r, s, l, 1e-3)


def test_the_spread_of_a_point_seen_once_is_zero_and_of_a_lost_point_unknown(qb):
    dem = _dem(qb, 150.0)
    s, l = _pixels(qb, 3)
    # "a" in two images (the same RPC twice, 2 px apart), "b" once, "c" once
    # far off the DEM.
    models = {"i1": qb, "i2": replace(qb, image_id="i2")}
    est = trace_points(models, ["a", "a", "b", "c"], ["i1", "i2", "i1", "i2"],
                       [s[0], s[0] + 2.0, s[1], 3 * qb.samp_off],
                       [l[0], l[0], l[1], 3 * qb.line_off], dem)
    assert est.point_id.tolist() == ["a", "b", "c"]
    assert est.n_images.tolist() == [2, 1, 0]
    assert est.spread[0] > 0 and est.spread[1] == 0.0 and np.isnan(est.spread[2])
    assert np.isnan(est.lon[2]) and est.per_measurement.status[3] != TraceStatus.OK
