"""Pushbroom line camera on a circular orbit around the WGS84 ellipsoid.

Frames: ECEF metres, time in seconds from the orbit's reference epoch. Earth
rotation is neglected (the orbit is a great circle fixed in ECEF), which keeps
the ground track straight and does not change the imaging geometry the
adjustment sees.

Body frame of the camera: x forward (along the velocity), y to the right, z
down (along the ellipsoid normal below the satellite: geodetic nadir). A detector column ``c`` looks along
``(tan(tilt), tan(pointing) + (c - c0) * ifov, 1)`` in the body frame, rotated
by the attitude (roll about x, pitch about y, yaw about z, each a bias plus a
drift in time). ``tilt`` is the along-track view angle (forward positive),
``pointing`` the cross-track view angle (right positive).

Image coordinates are pixels in the RPC convention (centre of the first pixel
= (0, 0)); line ``l`` is imaged at time ``t0 + l * line_period``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np

from ..geometry import detmath as dm
from ..geometry.geodesy import (GM, A, dot3, ecef_to_geodetic, enu_basis, geodetic_to_ecef,
                                intersect_ellipsoid, unit3)


@dataclass(frozen=True)
class Orbit:
    """A circular orbit through the zenith of a reference ground point.

    Attributes
    ----------
    lon, lat : float
        Degrees: the sub-satellite point at time 0 (before the cross-track
        offset).
    heading : float
        Degrees from north, clockwise: direction of the ground track at time 0.
    altitude : float
        Metres above the equatorial radius.
    cross_offset : float
        Metres: the track is shifted this far to the right of the reference
        point (passes on different dates).
    """

    lon: float
    lat: float
    heading: float
    altitude: float
    cross_offset: float = 0.0

    @property
    def radius(self) -> float:
        return A + self.altitude

    @property
    def angular_rate(self) -> float:
        """Radians per second."""
        return float(np.sqrt(GM / self.radius ** 3))

    @property
    def ground_speed(self) -> float:
        """Metres per second of the sub-satellite point (equatorial radius)."""
        return self.angular_rate * A

    @functools.cached_property
    def _basis(self):
        e, n, up = enu_basis(np.float64(self.lon), np.float64(self.lat))
        # Direction from the geocentre to a point on the ellipsoid normal of
        # the reference point: the satellite there has that point at nadir.
        q = geodetic_to_ecef(np.float64(self.lon), np.float64(self.lat), np.float64(0.0))
        u = q + self.altitude * up
        u /= np.linalg.norm(u)
        psi = np.radians(self.heading)
        t = dm.sin(psi) * e + dm.cos(psi) * n
        t -= np.dot(t, u) * u
        t /= np.linalg.norm(t)
        right = np.cross(t, u)
        # Shift the orbit plane sideways: rotate u about t by the offset angle.
        delta = self.cross_offset / A
        u2 = dm.cos(delta) * u + dm.sin(delta) * right
        v = np.cross(u2, np.cross(t, u2))
        v /= np.linalg.norm(v)
        return u2 / np.linalg.norm(u2), v

    def state(self, t):
        """Position and unit velocity (ECEF) at times ``t`` (s), shape (N, 3) each."""
        u, v = self._basis
        w = self.angular_rate * np.asarray(t, dtype=float)[..., None]
        pos = self.radius * (dm.cos(w) * u + dm.sin(w) * v)
        vel = -dm.sin(w) * u + dm.cos(w) * v
        return pos, vel


@dataclass(frozen=True)
class Attitude:
    """Attitude errors: bias (radians) and drift (radians per second) of roll,
    pitch and yaw, and an ephemeris offset (metres along, across, radial)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    position: tuple = (0.0, 0.0, 0.0)

    def angles(self, t):
        t = np.asarray(t, dtype=float)
        return (self.roll + self.roll_rate * t, self.pitch + self.pitch_rate * t,
                self.yaw + self.yaw_rate * t)

    def combined(self, other: "Attitude") -> "Attitude":
        return Attitude(self.roll + other.roll, self.pitch + other.pitch, self.yaw + other.yaw,
                        self.roll_rate + other.roll_rate, self.pitch_rate + other.pitch_rate,
                        self.yaw_rate + other.yaw_rate,
                        tuple(np.add(self.position, other.position)))


def _matvec(M, v):
    """M @ v for stacks (N, 3, 3) and (N, 3), elementwise in a fixed order
    (bitwise reproducible, unlike matmul whose BLAS path depends on alignment)."""
    return np.stack([M[:, i, 0] * v[:, 0] + M[:, i, 1] * v[:, 1] + M[:, i, 2] * v[:, 2]
                     for i in range(3)], axis=-1)


def _tmatvec(M, v):
    """M^T @ v for stacks (N, 3, 3) and (N, 3), fixed order."""
    return np.stack([M[:, 0, i] * v[:, 0] + M[:, 1, i] * v[:, 1] + M[:, 2, i] * v[:, 2]
                     for i in range(3)], axis=-1)


def _matmul(A_, B_):
    """A @ B for stacks (N, 3, 3), fixed order."""
    out = np.empty(np.broadcast_shapes(A_.shape, B_.shape))
    for i in range(3):
        for j in range(3):
            out[..., i, j] = (A_[..., i, 0] * B_[..., 0, j] + A_[..., i, 1] * B_[..., 1, j]
                              + A_[..., i, 2] * B_[..., 2, j])
    return out


def _rotation(roll, pitch, yaw):
    """Body-to-orbit rotation matrices, shape (N, 3, 3): Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = np.broadcast_arrays(roll, pitch, yaw)
    cr, sr = dm.cos(roll), dm.sin(roll)
    cp, sp = dm.cos(pitch), dm.sin(pitch)
    cy, sy = dm.cos(yaw), dm.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


@dataclass(frozen=True)
class PushbroomCamera:
    """One image of a pushbroom camera.

    Attributes
    ----------
    orbit : Orbit
    tilt, pointing : float
        Along-track and cross-track view angles (degrees).
    ifov : float
        Detector pitch over focal length (radians per pixel).
    width, height : int
        Samples per line and lines (pixels).
    t0 : float
        Time of line 0 (s).
    line_period : float
        Seconds per line.
    attitude : Attitude
        Errors applied to this camera (zero for the true camera).
    """

    orbit: Orbit
    tilt: float
    pointing: float
    ifov: float
    width: int
    height: int
    t0: float
    line_period: float
    attitude: Attitude = field(default_factory=Attitude)

    @property
    def c0(self) -> float:
        return (self.width - 1) / 2.0

    def with_errors(self, attitude: Attitude) -> "PushbroomCamera":
        return replace(self, attitude=self.attitude.combined(attitude))

    def _frame(self, t):
        """Camera position (N, 3) and body-to-ECEF rotation (N, 3, 3) at times t."""
        pos, vel = self.orbit.state(t)
        # The attitude reference is the geodetic nadir (ellipsoid normal below
        # the satellite), as satellites steer to.
        lon, lat, _ = ecef_to_geodetic(pos)
        _, _, up = enu_basis(lon, lat)
        down = -up
        x = unit3(vel - dot3(vel, down)[..., None] * down)
        y = np.cross(down, x)
        M = np.stack([x, y, down], axis=-1)   # columns: body axes in ECEF
        roll, pitch, yaw = self.attitude.angles(t)
        R = _matmul(M, _rotation(roll, pitch, yaw))
        off = np.asarray(self.attitude.position, dtype=float)
        pos = pos + off[0] * x + off[1] * y - off[2] * down
        return pos, R

    def image_to_ground(self, sample, line, h):
        """Image point and height to ground.

        Parameters
        ----------
        sample, line : array_like, shape (N,)
            Pixels, RPC convention.
        h : array_like, shape (N,) or scalar
            Metres above the WGS84 ellipsoid.

        Returns
        -------
        lon, lat : ndarray, shape (N,)
            Degrees.
        """
        sample = np.asarray(sample, dtype=float).ravel()
        line = np.asarray(line, dtype=float).ravel()
        t = self.t0 + line * self.line_period
        pos, R = self._frame(t)
        d_body = np.stack([np.full_like(sample, dm.tan(np.radians(self.tilt))),
                           dm.tan(np.radians(self.pointing)) + (sample - self.c0) * self.ifov,
                           np.ones_like(sample)], axis=-1)
        d = _matvec(R, d_body)
        xyz = intersect_ellipsoid(pos, d, np.broadcast_to(np.asarray(h, float), sample.shape))
        lon, lat, _ = ecef_to_geodetic(xyz)
        return lon, lat

    def ground_to_image(self, lon, lat, h, tol=1e-9, max_iter=40):
        """Ground to image by solving for the imaging time (secant method).

        Parameters
        ----------
        lon, lat : array_like, shape (N,)
            Degrees. ``h``: metres above the WGS84 ellipsoid.
        tol : float
            Stop a point when its time step is below ``tol`` lines.

        Returns
        -------
        sample, line : ndarray, shape (N,)
            Pixels, RPC convention.
        """
        lon = np.asarray(lon, float).ravel()
        X = geodetic_to_ecef(lon, np.asarray(lat, float).ravel(),
                             np.broadcast_to(np.asarray(h, float), lon.shape))
        tan_tilt = dm.tan(np.radians(self.tilt))

        def f(t, idx):
            pos, R = self._frame(t)
            b = _tmatvec(R, X[idx] - pos)
            return b[:, 0] / b[:, 2] - tan_tilt, b

        n = X.shape[0]
        mid = self.t0 + 0.5 * self.height * self.line_period
        ta = np.full(n, mid)
        tb = ta + 10 * self.line_period
        every = np.arange(n)
        fa, _ = f(ta, every)
        fb, _ = f(tb, every)
        active = np.ones(n, dtype=bool)
        for _ in range(max_iter):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            denom = fb[idx] - fa[idx]
            safe = denom != 0
            step = np.where(safe, fb[idx] * (tb[idx] - ta[idx]) / np.where(safe, denom, 1.0), 0.0)
            ta[idx], fa[idx] = tb[idx], fb[idx]
            tb[idx] = tb[idx] - step
            fb[idx], _ = f(tb[idx], idx)
            # A converged point is frozen: further secant steps only divide
            # rounding noise by rounding noise.
            active[idx[np.abs(step) < tol * self.line_period]] = False
        _, b = f(tb, every)
        line = (tb - self.t0) / self.line_period
        sample = self.c0 + (b[:, 1] / b[:, 2] - dm.tan(np.radians(self.pointing))) / self.ifov
        return sample, line

    def view_vector(self, sample, line):
        """Unit line-of-sight vectors (ECEF) and camera positions, shape (N, 3)."""
        sample = np.asarray(sample, dtype=float).ravel()
        line = np.asarray(line, dtype=float).ravel()
        pos, R = self._frame(self.t0 + line * self.line_period)
        d_body = np.stack([np.full_like(sample, dm.tan(np.radians(self.tilt))),
                           dm.tan(np.radians(self.pointing)) + (sample - self.c0) * self.ifov,
                           np.ones_like(sample)], axis=-1)
        d = _matvec(R, d_body)
        return unit3(d), pos


def local_radius(lat_deg):
    """Geocentric radius of the WGS84 ellipsoid (m) at geodetic latitude
    ``lat_deg``: the distance from the Earth's centre to the surface there."""
    from ..geometry.geodesy import B
    phi = np.radians(lat_deg)
    c, s = dm.cos(phi), dm.sin(phi)
    return np.sqrt(((A * A * c) ** 2 + (B * B * s) ** 2) / ((A * c) ** 2 + (B * s) ** 2))


def slant_range(altitude, off_nadir_deg, lat_deg=0.0):
    """Distance (m) from a satellite ``altitude`` m above the equatorial radius to
    the ground along a ray ``off_nadir_deg`` from nadir, on the sphere of the
    local geocentric radius at ``lat_deg``."""
    r = local_radius(lat_deg)
    R = A + altitude
    th = np.radians(off_nadir_deg)
    return R * dm.cos(th) - np.sqrt(r ** 2 - (R * dm.sin(th)) ** 2)


def ground_angle(altitude, off_nadir_deg, lat_deg=0.0):
    """Geocentric angle (radians) between the sub-satellite point and the point
    seen ``off_nadir_deg`` from nadir (sphere of the local geocentric radius)."""
    r = local_radius(lat_deg)
    R = A + altitude
    th = np.radians(off_nadir_deg)
    return dm.arcsin(R * dm.sin(th) / r) - th


def ifov_for_gsd(altitude, tilt_deg, pointing_deg, gsd, lat_deg=0.0):
    """Detector ifov (radians per pixel, in tangent units) giving a cross-track
    ground sample distance of ``gsd`` metres at the image centre.

    A detector line tilted along track by ``tilt`` sees through a focal path
    longer by 1/cos(tilt), hence the cosine. Cross-track pointing of a few
    degrees changes the result by well under 1 % and is only used for the range.
    """
    off = np.degrees(dm.arccos(dm.cos(np.radians(tilt_deg)) * dm.cos(np.radians(pointing_deg))))
    return gsd / (slant_range(altitude, off, lat_deg) * dm.cos(np.radians(tilt_deg)))
