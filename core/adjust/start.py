"""Start values of an adjustment and the datum of a free network: points
ray-traced onto the DEM (degrees, metres above the WGS84 ellipsoid), biases
zero, and the vendor RPCs' solution that a block without GCPs keeps."""

from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from ..data.block import Problem, Role, State
from ..errors import MeasurementError
from ..geometry.dem import Dem
from ..geometry.raytrace import RayTraceSettings, trace_points
from .kernel import IterationSettings, iterate
from .result import AdjustmentResult


def initial_state(problem: Problem, dem: Dem, settings: RayTraceSettings = RayTraceSettings(),
                  progress=None):
    """Start values: bias zero, tie and check points ray-traced onto the DEM
    (mean over their images), GCPs at their surveyed coordinates.
    ``progress`` (fraction done -> True to cancel) is polled once per image.

    A point none of whose rays reaches the DEM (outside its cover, on
    nodata) starts where its rays meet the DEM's fallback height (its
    median); the returned estimate's ``notes`` say how many.

    Raises
    ------
    MeasurementError
        When not even that places a point (its rays cannot be inverted).
    """
    models = dict(zip(problem.image_ids, problem.rpcs))
    est = trace_points(models, problem.point_ids[problem.obs_point],
                       np.array(problem.image_ids)[problem.obs_image],
                       problem.sample, problem.line, dem, settings, progress)
    index = {p: k for k, p in enumerate(est.point_id.tolist())}
    order = np.array([index[p] for p in problem.point_ids.tolist()])
    lon, lat, h = est.lon[order].copy(), est.lat[order].copy(), est.h[order].copy()
    ctl = problem.role == Role.CONTROL
    lon[ctl], lat[ctl], h[ctl] = problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2]
    bad = np.nonzero(~ctl & ~(np.isfinite(lon) & np.isfinite(lat) & np.isfinite(h)))[0]
    notes = ()
    if bad.size:
        h0 = float(getattr(dem, "fallback_height", np.nan))
        # Every ray of those points localized at that height, one call per
        # image, then averaged per point.
        rows = np.nonzero(np.isin(problem.obs_point, bad))[0]
        glon, glat, gh = (np.full(rows.size, np.nan) for _ in range(3))
        for j, rpc in enumerate(problem.rpcs):
            sel = np.nonzero(problem.obs_image[rows] == j)[0]
            if not sel.size:
                continue
            hk = h0 if np.isfinite(h0) else rpc.height_off
            loc = rpc.localize(problem.sample[rows[sel]], problem.line[rows[sel]],
                               np.full(sel.size, hk))
            ok = loc.converged
            glon[sel[ok]], glat[sel[ok]], gh[sel[ok]] = loc.lon[ok], loc.lat[ok], hk
        placed = np.isfinite(glon)
        pts = problem.obs_point[rows[placed]]
        n = np.bincount(pts, minlength=problem.n_points)
        has = n > 0
        for arr, vals in ((lon, glon), (lat, glat), (h, gh)):
            arr[has] = (np.bincount(pts, weights=vals[placed], minlength=problem.n_points)
                        [has] / n[has])
        still = bad[~(np.isfinite(lon[bad]) & np.isfinite(lat[bad]) & np.isfinite(h[bad]))]
        if still.size:
            names = ", ".join(problem.point_ids[still[:5]].tolist())
            raise MeasurementError(
                f"Point(s) {names}{' ...' if still.size > 5 else ''} cannot be placed: their "
                "rays reach neither the DEM nor its median height (RPC inversion failed).")
        ids = problem.point_ids[bad]
        notes = (f"{bad.size} of {problem.n_points} points have no DEM height under their rays "
                 f"(outside the DEM's cover or on nodata; e.g. {', '.join(ids[:5].tolist())}): "
                 f"they start at the DEM's median height ({h0:.1f} m), and their heights come "
                 "from their rays with a weak pull to it (sigma "
                 f"{getattr(dem, 'fallback_sigma', float('nan')):.0f} m) in the 3D methods; the "
                 "planar methods keep them at that height.",)
    est = replace(est, notes=notes)
    return State(bias=np.zeros((problem.n_images, 6)), lon=lon, lat=lat, h=h), est


def vendor_solution(problem: Problem, dem: Dem, models: np.ndarray, state: State,
                    settings: IterationSettings) -> AdjustmentResult:
    """The points where the vendor's RPCs put them: the same point
    parametrisation with the biases held at zero (priors of 1e-4 px), from
    ``state``; its residuals are those of the unadjusted block."""
    held = replace(problem, sigmas=replace(problem.sigmas, bias=1e-4, bias_linear=1e-4))
    ls = IterationSettings(max_iterations=min(settings.max_iterations, 10),
                           tol_plane=max(settings.tol_plane, 1e-2),
                           tol_height=max(settings.tol_height, 1e-2), tol_bias=1.0,
                           huber_k=settings.huber_k, precision=False)
    return iterate(held, dem, models, ls, state, "vendor")


def vendor_reference(problem: Problem, dem: Dem, models: np.ndarray, state: State,
                     settings: IterationSettings) -> Optional[np.ndarray]:
    """The datum of a free network (:func:`datum_constraints`): the points
    of :func:`vendor_solution`, (P, 3) lon, lat (degrees), h (metres above
    the ellipsoid); None when the block has GCPs or ``settings.datum`` is
    off."""
    if not settings.datum or not free_network(problem):
        return None
    r = vendor_solution(problem, dem, models, state, settings)
    return np.stack([r.state.lon, r.state.lat, r.state.h], axis=1)


def free_network(problem: Problem) -> bool:
    """True when the block has no GCP (its datum is the vendor's)."""
    return not np.any(problem.role == Role.CONTROL)


#: Warning of every free-network adjustment.
FREE_NETWORK_NOTE = ("No GCP: a free network. The block keeps the vendor RPCs' absolute "
                     "position (the adjusted points keep the position, orientation, scale and "
                     "shape of their intersection with the vendor's RPCs); only the images' "
                     "relative biases are adjusted.")
