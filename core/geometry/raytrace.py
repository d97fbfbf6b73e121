"""Ray tracing of image points onto a DEM.

For each image point the height is iterated: height -> planimetric position
(RPC localisation at that height) -> DEM height at that position, starting from
the RPC's HEIGHT_OFF, until the height change and the image residual are below
thresholds. Each position step is a Newton step on the RPC that accounts for the
DEM slope (the position's effect on the height it will be given), which makes
the iteration converge in a few steps instead of the plain fixed point's many.
In steep terrain seen obliquely the iteration can oscillate or diverge; such
points fall back to a bracketing search along the ray (scan from above the
highest DEM height down to below the lowest, first crossing, then bisection), so
the visible (first) intersection is found.

Points that leave the DEM, land on nodata or do not converge are reported with
a status code; their coordinates are NaN, never made-up numbers.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable, Dict, Optional

import numpy as np

from ..errors import CancelledError, MeasurementError
from ..grouping import rows_by_value
from . import detmath as dm
from .dem import Dem
from .geodesy import metres_per_degree
from .rpc import DOMAIN_LIMIT, RpcModel


class TraceStatus(enum.IntEnum):
    """Outcome of tracing one image point (compared and reported by name; a
    point the RPC cannot invert goes to the bracketing search, which ends in
    one of these)."""

    OK = enum.auto()
    OFF_DEM = enum.auto()        #: the ray meets no valid DEM cell (outside or nodata)
    NOT_CONVERGED = enum.auto()  #: no intersection found within the iteration limits


@dataclass(frozen=True)
class RayTraceSettings:
    """Settings of the ray tracing.

    Attributes
    ----------
    height_tolerance : float
        Converged when the height changes by less than this (metres) ...
    pixel_tolerance : float
        ... and the point projects within this many pixels of the measurement.
    max_iterations : int
        Iterations before a point goes to the bracketing search.
    scan_levels : int
        Height levels of the bracketing scan (between DEM min and max).
    chunk : int
        Points processed together (keeps the working arrays in cache).
    """

    height_tolerance: float = 0.01
    pixel_tolerance: float = 1e-4
    max_iterations: int = 20
    scan_levels: int = 64
    chunk: int = 32768


@dataclass(frozen=True)
class RayTraceResult:
    """Ground intersections of image points with the DEM.

    Attributes
    ----------
    lon, lat : ndarray, shape (N,)
        Degrees, WGS84; NaN where ``status`` is not OK.
    h : ndarray, shape (N,)
        Metres above the WGS84 ellipsoid; NaN where ``status`` is not OK.
    status : ndarray of int, shape (N,)
        :class:`TraceStatus` codes.
    iterations : ndarray of int, shape (N,)
        Iterations used (0 for points solved by the bracketing search only).
    bracketed : ndarray of bool, shape (N,)
        True where the bracketing fallback was used.
    outside_domain : ndarray of bool, shape (N,)
        True where the intersection lies far outside the RPC's normalised
        domain (extrapolated model).
    """

    lon: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    bracketed: np.ndarray
    outside_domain: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == TraceStatus.OK


def trace(rpc: RpcModel, sample, line, dem: Dem,
          settings: RayTraceSettings = RayTraceSettings()) -> RayTraceResult:
    """Intersect the lines of sight of image points of one image with a DEM.

    Parameters
    ----------
    rpc : RpcModel
        Model of the image.
    sample, line : array_like, shape (N,)
        Pixels, RPC convention (centre of the first pixel = (0, 0)).
    dem : Dem
        Heights in metres above the WGS84 ellipsoid.
    """
    sample = np.asarray(sample, dtype=float).ravel()
    line = np.asarray(line, dtype=float).ravel()
    n = sample.size
    lon = np.full(n, np.nan)
    lat = np.full(n, np.nan)
    h = np.full(n, np.nan)
    status = np.full(n, TraceStatus.NOT_CONVERGED, dtype=np.int8)
    iterations = np.zeros(n, dtype=np.int32)
    to_scan = np.zeros(n, dtype=bool)
    for a in range(0, n, settings.chunk):
        sl = slice(a, min(n, a + settings.chunk))
        _iterate(rpc, sample[sl], line[sl], dem, settings, lon[sl], lat[sl], h[sl],
                 status[sl], iterations[sl], to_scan[sl])
    bracketed = to_scan.copy()
    if to_scan.any():
        _bracket(rpc, sample, line, dem, settings, to_scan, lon, lat, h, status)
        # Polish the bracketed heights with an exact localisation.
        idx = np.nonzero(to_scan & (status == TraceStatus.OK))[0]
        if idx.size:
            loc = rpc.localize(sample[idx], line[idx], h[idx], lon0=lon[idx], lat0=lat[idx])
            lon[idx], lat[idx] = loc.lon, loc.lat
            gap = np.abs(dem.sample(loc.lon, loc.lat) - h[idx])
            bad = ~loc.converged | ~(gap < max(10 * settings.height_tolerance, 1e-3))
            status[idx[bad]] = TraceStatus.NOT_CONVERGED
    ok = status == TraceStatus.OK
    lon[~ok] = np.nan
    lat[~ok] = np.nan
    h[~ok] = np.nan
    outside = np.zeros(n, dtype=bool)
    if ok.any():
        outside[ok] = rpc.domain_excess(lon[ok], lat[ok], h[ok]) > DOMAIN_LIMIT
    return RayTraceResult(lon=lon, lat=lat, h=h, status=status, iterations=iterations,
                          bracketed=bracketed, outside_domain=outside)


def _affine_start(rpc, sample, line):
    """Starting ground positions at HEIGHT_OFF from an affine fit of the image
    to ground mapping on a 3 x 3 grid (degrees): a few pixels from the ray, for
    a tenth of the cost of localising every point."""
    gs = rpc.samp_off + np.array([-1.0, 0.0, 1.0]) * abs(rpc.samp_scale)
    gl = rpc.line_off + np.array([-1.0, 0.0, 1.0]) * abs(rpc.line_scale)
    S, L = np.meshgrid(gs, gl)
    loc = rpc.localize(S.ravel(), L.ravel(), rpc.height_off)
    ok = loc.converged
    A = np.stack([np.ones(ok.sum()), S.ravel()[ok], L.ravel()[ok]], axis=1)
    # An affine fit needs three grid points off one line.
    if ok.sum() < 3 or np.linalg.matrix_rank(A) < 3:
        loc = rpc.localize(sample, line, rpc.height_off, tol=1e-2)
        return loc.lon, loc.lat, loc.converged
    coef = np.linalg.lstsq(A, np.stack([loc.lon[ok], loc.lat[ok]], axis=1), rcond=None)[0]
    lon = coef[0, 0] + coef[1, 0] * sample + coef[2, 0] * line
    lat = coef[0, 1] + coef[1, 1] * sample + coef[2, 1] * line
    return lon, lat, np.ones(sample.size, dtype=bool)


def _iterate(rpc, sample, line, dem, settings, lon, lat, h, status, iterations, to_scan):
    """Slope-aware height iteration for one chunk (all outputs in place).

    The working arrays hold the active points only and shrink as points
    converge, so no iteration gathers or scatters the whole chunk.
    """
    lon[:], lat[:], ok = _affine_start(rpc, sample, line)
    hh, gx, gy = dem.sample_with_gradient(lon, lat)
    h[:] = hh
    active = ok & np.isfinite(hh)
    # Off the DEM at HEIGHT_OFF, or not invertible there: let the scan decide.
    to_scan[~active] = True
    tol_h, tol_px = settings.height_tolerance, settings.pixel_tolerance
    ids = np.nonzero(active)[0]
    x, y, z = lon[ids], lat[ids], h[ids]
    gx, gy = gx[ids], gy[ids]
    s_obs, l_obs = sample[ids], line[ids]
    prev_r = np.full(ids.size, np.inf)
    dh = np.full(ids.size, np.inf)
    J = None
    for it in range(1, settings.max_iterations + 1):
        if ids.size == 0:
            break
        # Projection first: most points end on a check that needs no partials.
        ps, pl = rpc.project(x, y, z)
        rs = s_obs - ps
        rl = l_obs - pl
        r = rs * rs + rl * rl
        iterations[ids] = it
        done = (r < tol_px * tol_px) & (np.abs(dh) < tol_h)
        # Diverging or oscillating: the residual does not shrink.
        stuck = ~done & (((it > 4) & (r > 0.25 * prev_r)) | ~np.isfinite(r))
        finished = done | stuck
        if finished.any():
            status[ids[done]] = TraceStatus.OK
            to_scan[ids[stuck]] = True
            lon[ids[done]], lat[ids[done]], h[ids[done]] = x[done], y[done], z[done]
            go = ~finished
            ids, x, y, z, gx, gy = ids[go], x[go], y[go], z[go], gx[go], gy[go]
            s_obs, l_obs, rs, rl, r = s_obs[go], l_obs[go], rs[go], rl[go], r[go]
            if J is not None:
                J = J[go]
        prev_r = r
        if ids.size == 0:
            break
        # The RPC's partials barely change over the few pixels of the later
        # steps: reuse them (a chord step) except on the first and on slow
        # iterations, and fold in the DEM slope of the current cell each time.
        if J is None or it > 3:
            J = rpc.project_with_partials(x, y, z)[2]
        a = J[:, 0, 0] + J[:, 0, 2] * gx
        b = J[:, 0, 1] + J[:, 0, 2] * gy
        c = J[:, 1, 0] + J[:, 1, 2] * gx
        d = J[:, 1, 1] + J[:, 1, 2] * gy
        det = a * d - b * c
        det = np.where(det == 0, np.nan, det)
        x = x + (d * rs - b * rl) / det
        y = y + (a * rl - c * rs) / det
        hn, gx, gy = dem.sample_with_gradient(x, y)
        dh = hn - z
        z = hn
    to_scan[ids] = True


def _bracket(rpc, sample, line, dem, settings, mask, lon, lat, h, status):
    """Bracketing search along the ray for the points in ``mask`` (in place)."""
    idx = np.nonzero(mask)[0]
    top = dem.h_max + 1.0
    bottom = dem.h_min - 1.0
    levels = np.linspace(top, bottom, max(settings.scan_levels, 2))
    m = idx.size
    f_prev = np.full(m, np.nan)
    h_prev = np.full(m, np.nan)
    lo = np.full(m, np.nan)   # height above terrain (f < 0)
    hi = np.full(m, np.nan)   # height below terrain (f >= 0)
    found = np.zeros(m, dtype=bool)
    glon = np.full(m, rpc.lon_off)
    glat = np.full(m, rpc.lat_off)
    for level in levels:
        todo = ~found
        if not todo.any():
            break
        loc = rpc.localize(sample[idx[todo]], line[idx[todo]], level,
                           lon0=glon[todo], lat0=glat[todo])
        glon[todo] = np.where(loc.converged, loc.lon, glon[todo])
        glat[todo] = np.where(loc.converged, loc.lat, glat[todo])
        f = np.where(loc.converged, dem.sample(loc.lon, loc.lat) - level, np.nan)
        t = np.nonzero(todo)[0]
        cross = (f >= 0) & (f_prev[t] < 0)
        lo[t[cross]] = h_prev[t[cross]]
        hi[t[cross]] = level
        found[t[cross]] = True
        f_prev[t] = f
        h_prev[t] = level
    ok = found
    for _ in range(60):
        if not ok.any():
            break
        mid = 0.5 * (lo + hi)
        k = np.nonzero(ok)[0]
        loc = rpc.localize(sample[idx[k]], line[idx[k]], mid[k], lon0=glon[k], lat0=glat[k])
        f = dem.sample(loc.lon, loc.lat) - mid[k]
        below = f >= 0
        hi[k[below]] = mid[k[below]]
        lo[k[~below & np.isfinite(f)]] = mid[k[~below & np.isfinite(f)]]
        glon[k] = loc.lon
        glat[k] = loc.lat
        if np.all(np.abs(hi[k] - lo[k]) < 0.1 * settings.height_tolerance):
            break
    hh = 0.5 * (lo + hi)
    status[idx[found]] = TraceStatus.OK
    status[idx[~found]] = TraceStatus.OFF_DEM
    h[idx[found]] = hh[found]
    lon[idx] = glon
    lat[idx] = glat


# ---------------------------------------------------------------------------
# Points seen in several images

@dataclass(frozen=True)
class PointEstimate:
    """Initial ground positions of points from the rays of all their images.

    Attributes
    ----------
    point_id : ndarray of str, shape (P,)
    lon, lat : ndarray, shape (P,)
        Mean of the intersections of the point's rays with the DEM (degrees).
    h : ndarray, shape (P,)
        DEM height at the mean position (metres above the WGS84 ellipsoid).
    n_images : ndarray of int, shape (P,)
        Images whose ray reached the DEM.
    spread : ndarray, shape (P,)
        Largest horizontal distance (metres) between an image's intersection
        and the mean: the disagreement of the images before adjustment.
    per_measurement : RayTraceResult
        The intersection of every measurement, in the order given.
    notes : tuple of str
        What the caller did about points without a DEM height.
    """

    point_id: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    n_images: np.ndarray
    spread: np.ndarray
    per_measurement: RayTraceResult
    notes: tuple = ()


def trace_points(models: Dict[str, RpcModel], point_id, image_id, sample, line, dem: Dem,
                 settings: RayTraceSettings = RayTraceSettings(),
                 progress: Optional[Callable[[float], bool]] = None) -> PointEstimate:
    """Trace every measurement onto the DEM and average per point.

    Parameters
    ----------
    models : dict image_id -> RpcModel
    point_id, image_id : array_like of str, shape (M,)
    sample, line : array_like, shape (M,)
        Pixels, RPC convention.
    progress : callable, optional
        Called with the fraction done (0..1); returning True cancels the run
        (:class:`CancelledError`).

    Raises
    ------
    MeasurementError
        When a measurement refers to an image that has no model.
    """
    point_id = np.asarray(point_id).astype(str)
    image_id = np.asarray(image_id).astype(str)
    sample = np.asarray(sample, dtype=float)
    line = np.asarray(line, dtype=float)
    m = point_id.size
    lon = np.full(m, np.nan)
    lat = np.full(m, np.nan)
    h = np.full(m, np.nan)
    status = np.full(m, TraceStatus.NOT_CONVERGED, dtype=np.int8)
    iters = np.zeros(m, dtype=np.int32)
    bracketed = np.zeros(m, dtype=bool)
    outside = np.zeros(m, dtype=bool)
    codes, code = np.unique(image_id, return_inverse=True)
    images = codes.tolist()
    missing = [i for i in images if i not in models]
    if missing:
        raise MeasurementError(f"Measurements refer to image(s) {', '.join(missing)} that were "
                               "not given as input rasters.")
    for k, (img, sel) in enumerate(zip(images, rows_by_value(code, len(images)))):
        r = trace(models[img], sample[sel], line[sel], dem, settings)
        lon[sel], lat[sel], h[sel] = r.lon, r.lat, r.h
        status[sel], iters[sel] = r.status, r.iterations
        bracketed[sel], outside[sel] = r.bracketed, r.outside_domain
        if progress is not None and progress((k + 1) / len(images)):
            raise CancelledError("Ray tracing cancelled.")
    per = RayTraceResult(lon=lon, lat=lat, h=h, status=status, iterations=iters,
                         bracketed=bracketed, outside_domain=outside)
    uid, inv = np.unique(point_id, return_inverse=True)
    ok = status == TraceStatus.OK
    cnt = np.bincount(inv[ok], minlength=uid.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        mlon = np.bincount(inv[ok], weights=lon[ok], minlength=uid.size) / cnt
        mlat = np.bincount(inv[ok], weights=lat[ok], minlength=uid.size) / cnt
    mx, my = metres_per_degree(mlat[inv])
    dist = dm.hypot((lon - mlon[inv]) * mx, (lat - mlat[inv]) * my)
    spread = np.zeros(uid.size)
    np.maximum.at(spread, inv[ok], dist[ok])
    spread[cnt == 0] = np.nan
    mh = dem.sample(mlon, mlat)
    return PointEstimate(point_id=uid, lon=mlon, lat=mlat, h=mh, n_images=cnt, spread=spread,
                         per_measurement=per)
