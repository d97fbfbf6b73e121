"""Seeded analytic terrain and reference DEMs with chosen errors.

The true surface is a sum of plane waves with random directions and phases
and amplitudes growing with wavelength (a rough, fractal-like relief), scaled
so that its range over the block equals the chosen relief. Heights are metres
above the WGS84 ellipsoid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import detmath as dm
from ..geometry.geodesy import metres_per_degree


@dataclass(frozen=True)
class Terrain:
    """h(lon, lat) = base + sum_k a_k sin(k_k . x + phi_k), x in local metres.

    Attributes
    ----------
    lon0, lat0 : float
        Degrees: origin of the local metric frame.
    base : float
        Metres above the WGS84 ellipsoid (constant term of the sum).
    amplitudes, kx, ky, phases : ndarray, shape (K,)
        Metres, radians per metre (east, north), radians.
    """

    lon0: float
    lat0: float
    base: float
    amplitudes: np.ndarray
    kx: np.ndarray
    ky: np.ndarray
    phases: np.ndarray

    @classmethod
    def random(cls, seed, lon0, lat0, extent_m, relief, base, n_waves=40,
               min_wavelength=600.0):
        """A seeded terrain whose range over a square of ``extent_m`` metres
        around (lon0, lat0) is ``relief`` metres, lowest at ``base`` metres."""
        rng = np.random.default_rng(seed)
        wl = dm.exp(rng.uniform(dm.log(min_wavelength), dm.log(max(2 * extent_m, 2 * min_wavelength)),
                                n_waves))
        ang = rng.uniform(0, 2 * np.pi, n_waves)
        k = 2 * np.pi / wl
        amp = wl ** 1.1
        t = cls(lon0, lat0, 0.0, amp, k * dm.cos(ang), k * dm.sin(ang),
                rng.uniform(0, 2 * np.pi, n_waves))
        x = np.linspace(-extent_m / 2, extent_m / 2, 200)
        X, Y = np.meshgrid(x, x)
        z = t._at_xy(X, Y)
        scale = relief / (z.max() - z.min()) if relief > 0 else 0.0
        return cls(lon0, lat0, base - scale * z.min(), amp * scale, t.kx, t.ky, t.phases)

    def rescaled(self, lon, lat, relief, base) -> "Terrain":
        """The same shape scaled so that its heights at the sample points
        ``lon, lat`` (degrees) span ``base`` to ``base + relief`` metres."""
        z = self.height(lon, lat) - self.base
        if relief <= 0 or z.max() - z.min() <= 0:
            return Terrain(self.lon0, self.lat0, float(base), self.amplitudes * 0.0, self.kx,
                           self.ky, self.phases)
        scale = relief / (z.max() - z.min())
        return Terrain(self.lon0, self.lat0, base - scale * z.min(), self.amplitudes * scale,
                       self.kx, self.ky, self.phases)

    def _xy(self, lon, lat):
        mx, my = metres_per_degree(self.lat0)
        return (np.asarray(lon) - self.lon0) * mx, (np.asarray(lat) - self.lat0) * my

    def _at_xy(self, x, y):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        out = np.zeros(np.broadcast(x, y).shape)
        for a, kx, ky, ph in zip(self.amplitudes, self.kx, self.ky, self.phases):
            out += a * dm.sin(kx * x + ky * y + ph)
        return out

    def height(self, lon, lat):
        """True height (metres above the WGS84 ellipsoid) at lon, lat (degrees)."""
        x, y = self._xy(lon, lat)
        return self.base + self._at_xy(x, y)


@dataclass(frozen=True)
class DemSpec:
    """A reference DEM to sample from the terrain.

    Attributes
    ----------
    name : str
        File stem, e.g. "srtm_like".
    spacing_arcsec : float
        Grid spacing in arc seconds (3 ~ 90 m, 1 ~ 30 m, 1/3 ~ 10 m).
    bias : float
        Vertical bias (metres).
    tilt : tuple of float
        Metres per kilometre east and north.
    noise_sigma : float
        Standard deviation of the correlated noise (metres).
    noise_corr : float
        Correlation length of the noise (metres).
    """

    name: str
    spacing_arcsec: float
    bias: float = 0.0
    tilt: tuple = (0.0, 0.0)
    noise_sigma: float = 0.0
    noise_corr: float = 300.0


def sample_dem(terrain: Terrain, spec: DemSpec, bounds, seed):
    """Grid heights of a reference DEM over ``bounds`` = (lon0, lat0, lon1, lat1).

    Returns
    -------
    heights : ndarray, shape (rows, cols)
        Metres above the WGS84 ellipsoid, at cell centres.
    geotransform : tuple
        GDAL geotransform in EPSG:4326.
    """
    from scipy.ndimage import gaussian_filter

    d = spec.spacing_arcsec / 3600.0
    lon0, lat0, lon1, lat1 = bounds
    cols = int(np.ceil((lon1 - lon0) / d))
    rows = int(np.ceil((lat1 - lat0) / d))
    lon = lon0 + (np.arange(cols) + 0.5) * d
    lat = lat1 - (np.arange(rows) + 0.5) * d
    mx, my = metres_per_degree(terrain.lat0)
    z = np.empty((rows, cols))
    chunk = max(1, 2_000_000 // max(cols, 1))
    for r0 in range(0, rows, chunk):
        LON, LAT = np.meshgrid(lon, lat[r0:r0 + chunk])
        z[r0:r0 + chunk] = terrain.height(LON, LAT)
    xe = (lon - terrain.lon0) * mx / 1000.0
    yn = (lat - terrain.lat0) * my / 1000.0
    z += spec.bias + spec.tilt[0] * xe[None, :] + spec.tilt[1] * yn[:, None]
    if spec.noise_sigma > 0:
        rng = np.random.default_rng(seed)
        white = rng.standard_normal((rows, cols))
        cell_m = d * my
        noise = gaussian_filter(white, sigma=max(spec.noise_corr / cell_m, 0.5), mode="wrap")
        noise *= spec.noise_sigma / noise.std()
        z += noise
    return z, (lon0, d, 0.0, lat1, 0.0, -d)
