"""Terrain-independent fitting of RPC00B models to a physical camera.

The camera's image is covered by a 3D grid: image points on a regular grid,
each localised at several heights spanning the height range. The rational
functions are fitted to the grid by linearised least squares, re-weighted by
the denominator (so the fit minimises image-space errors), and checked on an
independent grid at the midpoints of the fitting grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import detmath as dm
from ..geometry.rpc import RpcModel, _terms, fit_rational


@dataclass(frozen=True)
class RpcFit:
    """A fitted RPC model and its fit errors (pixels) on the check grid."""

    model: RpcModel
    max_error: float
    rms_error: float


def _grid(camera, h_min, h_max, n_xy, n_h, offset=0.0):
    s = np.linspace(0, camera.width - 1, n_xy)
    l = np.linspace(0, camera.height - 1, n_xy)
    h = np.linspace(h_min, h_max, n_h)
    if offset:
        s = 0.5 * (s[:-1] + s[1:])
        l = 0.5 * (l[:-1] + l[1:])
        h = 0.5 * (h[:-1] + h[1:])
    S, L, H = np.meshgrid(s, l, h, indexing="ij")
    S, L, H = S.ravel(), L.ravel(), H.ravel()
    lon, lat = camera.image_to_ground(S, L, H)
    return S, L, lon, lat, H


def fit_rpc(camera, image_id, h_min, h_max, n_xy=21, n_h=7) -> RpcFit:
    """Fit an RPC00B model to ``camera`` over heights ``h_min..h_max`` (metres
    above the WGS84 ellipsoid).

    Returns
    -------
    RpcFit
        The model (pixels in the RPC convention, centre of first pixel = 0) and
        its maximum and RMS error on an independent check grid, in pixels.
    """
    h_lo, h_hi = float(h_min), float(h_max)
    if h_hi - h_lo < 100.0:
        mid = 0.5 * (h_lo + h_hi)
        h_lo, h_hi = mid - 50.0, mid + 50.0
    S, L, lon, lat, H = _grid(camera, h_lo, h_hi, n_xy, n_h)
    lon_off, lat_off = float(np.mean(lon)), float(np.mean(lat))
    lon_scale = float(np.max(np.abs(lon - lon_off)))
    lat_scale = float(np.max(np.abs(lat - lat_off)))
    h_off = 0.5 * (h_lo + h_hi)
    h_scale = 0.5 * (h_hi - h_lo)
    samp_off, samp_scale = (camera.width - 1) / 2.0, camera.width / 2.0
    line_off, line_scale = (camera.height - 1) / 2.0, camera.height / 2.0
    T = _terms((lon - lon_off) / lon_scale, (lat - lat_off) / lat_scale, (H - h_off) / h_scale)
    sn, sd = fit_rational(T, (S - samp_off) / samp_scale)
    ln, ld = fit_rational(T, (L - line_off) / line_scale)
    model = RpcModel(image_id=image_id, line_off=line_off, samp_off=samp_off, lat_off=lat_off,
                     lon_off=lon_off, height_off=h_off, line_scale=line_scale,
                     samp_scale=samp_scale, lat_scale=lat_scale, lon_scale=lon_scale,
                     height_scale=h_scale, line_num=ln, line_den=ld, samp_num=sn, samp_den=sd,
                     width=camera.width, height=camera.height, source="simulated")
    cS, cL, clon, clat, cH = _grid(camera, h_lo, h_hi, n_xy, n_h, offset=True)
    ps, pl = model.project(clon, clat, cH)
    err = dm.hypot(ps - cS, pl - cL)
    return RpcFit(model=model, max_error=float(err.max()), rms_error=float(np.sqrt(np.mean(err ** 2))))
