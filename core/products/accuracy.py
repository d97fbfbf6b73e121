"""Check-point accuracy in the UTM zone of the block (metres), and residual
statistics per image.

Only check points the adjustment located are scored: a point whose height
nothing fixes (:func:`not_located`) sits at the DEM's fallback height, and
its "error" says nothing of the adjustment."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..adjust.bundle import BundleSettings
from ..adjust.convergence import max_intersection_angles
from ..adjust.result import height_source
from ..data.block import Problem, Role
from ..data.connectivity import connected_parts
from ..geometry import detmath as dm
from ..geometry.geodesy import transform_arrays


def utm_epsg(lon, lat) -> int:
    """EPSG code of the WGS84 UTM zone containing (lon, lat) degrees."""
    zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
    return (32600 if lat >= 0 else 32700) + zone


@dataclass(frozen=True)
class CheckAccuracy:
    """Differences adjusted minus surveyed at check points, in UTM metres.

    Attributes
    ----------
    point_ids : ndarray of str, shape (C,)
    dx, dy, dh : ndarray, shape (C,)
        Easting, northing, height differences (m).
    rms_x, rms_y, rms_plane, rms_z, max_x, max_y, max_plane, max_z : float
    epsg : int
        The UTM zone used.
    not_located : tuple of str
        Check points left out of the figures: not located
        (:func:`not_located`).
    """

    point_ids: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dh: np.ndarray
    rms_x: float
    rms_y: float
    rms_plane: float
    rms_z: float
    max_x: float
    max_y: float
    max_plane: float
    max_z: float
    epsg: int
    not_located: tuple = ()

    @property
    def n(self) -> int:
        return int(self.point_ids.size)

    def as_dict(self):
        return {"n_check": self.n, "rms_x": self.rms_x, "rms_y": self.rms_y,
                "rms_plane": self.rms_plane, "rms_z": self.rms_z, "max_x": self.max_x,
                "max_y": self.max_y, "max_plane": self.max_plane, "max_z": self.max_z,
                "epsg": self.epsg}


def differences(point_ids, lon, lat, h, ref_lon, ref_lat, ref_h, epsg=None) -> CheckAccuracy:
    """Accuracy of (lon, lat, h) against reference coordinates (degrees,
    metres above the ellipsoid), in UTM metres."""
    from pyproj import Transformer

    lon, lat, h = (np.asarray(v, float) for v in (lon, lat, h))
    ref_lon, ref_lat, ref_h = (np.asarray(v, float) for v in (ref_lon, ref_lat, ref_h))
    if epsg is None:
        epsg = utm_epsg(float(np.mean(ref_lon)), float(np.mean(ref_lat))) if ref_lon.size else 32631
    t = Transformer.from_crs(4326, epsg, always_xy=True)
    x, y = transform_arrays(t, lon, lat)
    xr, yr = transform_arrays(t, ref_lon, ref_lat)
    dx, dy, dh = x - xr, y - yr, h - ref_h

    def rms(v):
        return float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan")

    def mx(v):
        return float(np.max(np.abs(v))) if v.size else float("nan")

    plane = dm.hypot(dx, dy)
    return CheckAccuracy(point_ids=np.asarray(point_ids), dx=dx, dy=dy, dh=dh, rms_x=rms(dx),
                         rms_y=rms(dy), rms_plane=rms(plane), rms_z=rms(dh), max_x=mx(dx),
                         max_y=mx(dy), max_plane=mx(plane), max_z=mx(dh), epsg=epsg)


#: The status of a point that cannot be located, in the adjusted points.
NOT_LOCATED = "not located"
#: Rays that meet under less than this (degrees) do not locate a point off
#: the DEM: the bundle's smallest intersection angle.
LOCATING_ANGLE = BundleSettings().min_angle


def not_located(problem: Problem, result, dem) -> np.ndarray:
    """The points (GCPs never) whose position nothing fixes, bool (P,): no
    DEM height at their adjusted position (outside the DEM's cover or on
    nodata) while they are seen in one image only, their height is taken
    from the DEM ("dem" by :func:`result.height_source`: the planar methods,
    the bundle's points whose rays do not intersect), or their rays meet
    under less than LOCATING_ANGLE. Such a point sits at the DEM's fallback
    height (metres above the ellipsoid), or where its nearly parallel rays
    put it, and its planimetry follows that height's error along its ray."""
    hd = dem.sample(result.state.lon, result.state.lat)
    off = (problem.role != Role.CONTROL) & ~np.isfinite(hd)
    unfixed = (problem.images_of_point() < 2) | (height_source(problem, result) == "dem")
    if (off & ~unfixed).any():
        unfixed = unfixed | (max_intersection_angles(problem) < LOCATING_ANGLE)
    return off & unfixed


def not_located_warning(acc: CheckAccuracy, first: int = 5) -> str:
    """The warning of the check points ``acc`` leaves out as not located
    (empty when none is)."""
    ids = acc.not_located
    if not ids:
        return ""
    more = f" and {len(ids) - first} more" if len(ids) > first else ""
    return (f"{len(ids)} check point(s) cannot be located ({', '.join(ids[:first])}{more}): "
            "no DEM height where their rays reach the ground, and no intersection of rays to "
            "fix their height (seen in one image, or rays that do not intersect or meet under "
            f"less than {LOCATING_ANGLE:g} degrees); status 'not located', not scored: the check "
            f"RMS and N_CHECK cover the other {acc.n}. Extend the DEM's cover or measure them "
            "in more images.")


def check_accuracy(problem: Problem, state, exclude=None, within=None) -> CheckAccuracy:
    """Accuracy of the adjusted check points of ``problem`` (role CHECK),
    those in ``exclude`` (bool (P,), e.g. :func:`not_located`) left out and
    named in ``not_located``; only the points in ``within`` (bool (P,)) when
    given."""
    chk = problem.role == Role.CHECK
    if within is not None:
        chk = chk & np.asarray(within, dtype=bool)
    left = np.zeros(chk.shape, dtype=bool) if exclude is None else \
        chk & np.asarray(exclude, dtype=bool)
    chk = chk & ~left
    acc = differences(problem.point_ids[chk], state.lon[chk], state.lat[chk], state.h[chk],
                      problem.survey[chk, 0], problem.survey[chk, 1], problem.survey[chk, 2])
    if left.any():
        acc = replace(acc, not_located=tuple(problem.point_ids[left].tolist()))
    return acc


def accuracy_by_part(problem: Problem, state, exclude=None):
    """The check-point accuracy of each connected part of the block
    (:func:`connectivity.connected_parts`) that has check points, as
    (Part, CheckAccuracy) pairs; empty for a block in one part. ``exclude``
    as in :func:`check_accuracy`."""
    parts, point_part, _ = connected_parts(problem)
    if len(parts) < 2:
        return []
    return [(part, check_accuracy(problem, state, exclude, within=point_part == k))
            for k, part in enumerate(parts) if part.n_check]


def per_image_rms(problem: Problem, residuals: np.ndarray, mask=None):
    """RMS residual (pixels, sample and line together) and measurement count
    per image, shape (I,) each, over the measurements in ``mask`` (all by
    default)."""
    keep = np.ones(problem.n_obs, dtype=bool) if mask is None else np.asarray(mask, bool)
    sq = np.sum(residuals ** 2, axis=1)
    n = np.bincount(problem.obs_image[keep], minlength=problem.n_images)
    s = np.bincount(problem.obs_image[keep], weights=sq[keep], minlength=problem.n_images)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(s / (2 * np.maximum(n, 1))), n


def per_point_rms(problem: Problem, residuals: np.ndarray):
    """RMS residual (pixels) per point, shape (P,)."""
    sq = np.sum(residuals ** 2, axis=1)
    n = np.bincount(problem.obs_point, minlength=problem.n_points)
    s = np.bincount(problem.obs_point, weights=sq, minlength=problem.n_points)
    return np.sqrt(s / (2 * np.maximum(n, 1)))


def ground_shift(rpc, pixel_params, lon, lat, h):
    """How far an image's bias correction moves its ground positions.

    For ground points ``lon, lat`` (degrees), ``h`` (metres above the WGS84
    ellipsoid), the pixel the vendor's RPC sees them at is, under the model
    corrected by ``pixel_params`` (e0, e1, e2, f0, f1, f2 in pixels and pixels
    per pixel, RPC convention), the image of another ground point at the
    same height. Returns its offset east and north (metres), shape (N, 2):
    the datum shift of the refined model there (first order: the inverse of
    the RPC's ground-to-image Jacobian applied to minus the correction).
    """
    from ..geometry.geodesy import metres_per_degree

    lon, lat, h = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (lon, lat, h))
    s, l, J = rpc.project_with_partials(lon, lat, h)
    e = np.asarray(pixel_params, dtype=float)
    corr = np.stack([e[0] + e[1] * s + e[2] * l, e[3] + e[4] * s + e[5] * l], axis=1)
    mx, my = metres_per_degree(lat)
    Jm = np.stack([J[:, :, 0] / mx[:, None], J[:, :, 1] / my[:, None]], axis=2)   # px per m
    return -np.linalg.solve(Jm, corr[:, :, None])[:, :, 0]
