"""WGS84 geodesy: geodetic <-> ECEF and local frames (metres, degrees)."""

import numpy as np

from . import detmath as dm

A = 6378137.0                      #: WGS84 semi-major axis (m)
F = 1 / 298.257223563              #: WGS84 flattening
B = A * (1 - F)                    #: semi-minor axis (m)
E2 = F * (2 - F)                   #: first eccentricity squared
GM = 3.986004418e14                #: Earth's gravitational constant (m^3/s^2)


def metres_per_degree(lat):
    """Metres per degree of longitude and of latitude at latitude ``lat``
    (degrees): the WGS84 radii of curvature (prime vertical, meridian)."""
    phi = np.radians(np.asarray(lat, dtype=float))
    w = np.sqrt(1 - E2 * dm.sin(phi) ** 2)
    n_radius = A / w
    m_radius = A * (1 - E2) / w ** 3
    return np.radians(1.0) * n_radius * dm.cos(phi), np.radians(1.0) * m_radius


def dot3(a, b):
    """Row-wise dot product of (..., 3) arrays, in a fixed order (numpy's
    reductions may change their summation order with memory alignment)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def unit3(v):
    """Row-wise unit vectors of a (..., 3) array (fixed-order norm)."""
    return v / np.sqrt(dot3(v, v))[..., None]


def geodetic_to_ecef(lon, lat, h):
    """lon, lat (degrees), h (metres above the ellipsoid) -> ECEF x, y, z (m)."""
    lam = np.radians(lon)
    phi = np.radians(lat)
    n = A / np.sqrt(1 - E2 * dm.sin(phi) ** 2)
    x = (n + h) * dm.cos(phi) * dm.cos(lam)
    y = (n + h) * dm.cos(phi) * dm.sin(lam)
    z = (n * (1 - E2) + h) * dm.sin(phi)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz):
    """ECEF (m), shape (..., 3) -> lon, lat (degrees), h (metres).

    Bowring's start and Newton iterations on latitude; converged to far below a
    micrometre for points within thousands of km of the surface.
    """
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = dm.hypot(x, y)
    lon = np.degrees(dm.arctan2(y, x))
    theta = dm.arctan2(z * A, p * B)
    ep2 = (A * A - B * B) / (B * B)
    phi = dm.arctan2(z + ep2 * B * dm.sin(theta) ** 3, p - E2 * A * dm.cos(theta) ** 3)
    for _ in range(3):
        n = A / np.sqrt(1 - E2 * dm.sin(phi) ** 2)
        h = p / dm.cos(phi) - n
        phi = dm.arctan2(z, p * (1 - E2 * n / (n + h)))
    n = A / np.sqrt(1 - E2 * dm.sin(phi) ** 2)
    # Height formula stable at all latitudes.
    h = p * dm.cos(phi) + z * dm.sin(phi) - A * A / n
    return lon, np.degrees(phi), h


def enu_basis(lon, lat):
    """East, north, up unit vectors (ECEF) at lon, lat (degrees); shape (..., 3) each."""
    lam = np.radians(lon)
    phi = np.radians(lat)
    e = np.stack([-dm.sin(lam), dm.cos(lam), np.zeros_like(lam)], axis=-1)
    n = np.stack([-dm.sin(phi) * dm.cos(lam), -dm.sin(phi) * dm.sin(lam), dm.cos(phi)], axis=-1)
    u = np.stack([dm.cos(phi) * dm.cos(lam), dm.cos(phi) * dm.sin(lam), dm.sin(phi)], axis=-1)
    return e, n, u


def intersect_ellipsoid(origin, direction, h, iterations=4):
    """Points where rays reach geodetic height ``h`` (metres); first crossing.

    Parameters
    ----------
    origin, direction : ndarray, shape (N, 3)
        ECEF metres; directions need not be unit vectors.
    h : ndarray, shape (N,) or scalar
        Metres above the ellipsoid.

    Returns
    -------
    xyz : ndarray, shape (N, 3)
        ECEF metres (NaN where the ray misses).
    """
    d = unit3(direction)
    h = np.broadcast_to(np.asarray(h, dtype=float), origin.shape[:-1])
    # Start: the ellipsoid inflated by h, exact for h = 0.
    a = A + h
    b = B + h
    qa = (d[..., 0] ** 2 + d[..., 1] ** 2) / a ** 2 + d[..., 2] ** 2 / b ** 2
    qb = 2 * ((origin[..., 0] * d[..., 0] + origin[..., 1] * d[..., 1]) / a ** 2
              + origin[..., 2] * d[..., 2] / b ** 2)
    qc = (origin[..., 0] ** 2 + origin[..., 1] ** 2) / a ** 2 + origin[..., 2] ** 2 / b ** 2 - 1
    disc = qb * qb - 4 * qa * qc
    tau = (-qb - np.sqrt(np.where(disc >= 0, disc, np.nan))) / (2 * qa)
    for _ in range(iterations):
        p = origin + tau[..., None] * d
        lon, lat, hh = ecef_to_geodetic(p)
        _, _, up = enu_basis(lon, lat)
        tau = tau + (h - hh) / dot3(d, up)
    return origin + tau[..., None] * d


def transform_arrays(transformer, *coords):
    """``transformer.transform(*coords)`` (a pyproj Transformer; coordinates
    in its CRSs' units, e.g. degrees or metres) on arrays of any shape,
    returned as float arrays of the inputs' broadcast shape.

    pyproj 3.7 first tries its one-point path, which takes a one-element
    array for a scalar: numpy 2 deprecates that conversion (a warning now,
    an error later) and the results come back as Python floats. A
    one-element input therefore goes through as two copies of its point."""
    arrays = np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in coords))
    shape, size = arrays[0].shape, arrays[0].size
    flat = [a.ravel() for a in arrays]
    if size == 1:
        flat = [np.repeat(a, 2) for a in flat]
    out = transformer.transform(*flat)
    return tuple(np.asarray(o, dtype=float)[:size].reshape(shape) for o in out)
