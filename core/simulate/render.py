"""Rendering a textured ground into simulated images (for orthorectification
tests): each pixel's line of sight is traced onto the true terrain with the
true camera, and a seeded analytic texture is evaluated there.

Lines of sight are traced on a coarse grid of pixels and the ground positions
interpolated in between (the mapping is smooth at that scale); the texture is
evaluated at every pixel.
"""

from __future__ import annotations

import numpy as np

from .. import detmath as dm
from ..geodesy import metres_per_degree


class Texture:
    """A seeded ground texture, values 0-255, in local metres around
    (lon0, lat0): plane waves of 12-400 m wavelength (fields, roads, roofs)."""

    def __init__(self, lon0, lat0, seed, n_waves=24):
        rng = np.random.default_rng(seed)
        self.lon0, self.lat0 = lon0, lat0
        self.mx, self.my = metres_per_degree(lat0)
        wl = dm.exp(rng.uniform(dm.log(12.0), dm.log(400.0), n_waves))
        ang = rng.uniform(0, 2 * np.pi, n_waves)
        self.kx = 2 * np.pi / wl * dm.cos(ang)
        self.ky = 2 * np.pi / wl * dm.sin(ang)
        self.ph = rng.uniform(0, 2 * np.pi, n_waves)
        self.amp = rng.uniform(0.5, 1.0, n_waves)

    def value(self, lon, lat):
        x = (np.asarray(lon) - self.lon0) * self.mx
        y = (np.asarray(lat) - self.lat0) * self.my
        v = np.zeros(np.shape(x))
        for a, kx, ky, ph in zip(self.amp, self.kx, self.ky, self.ph):
            v += a * dm.sin(kx * x + ky * y + ph)
        v /= np.sqrt(0.5 * np.sum(self.amp ** 2))
        return np.clip(128 + 45 * v, 0, 255)


def trace_on_terrain(camera, terrain, sample, line, iterations=12):
    """Ground positions (degrees) where pixels' lines of sight meet the true
    terrain (fixed-point on the height, fine for the presets' slopes)."""
    h = np.full(np.shape(sample), terrain.base)
    lon = lat = None
    for _ in range(iterations):
        lon, lat = camera.image_to_ground(sample, line, h)
        h = terrain.height(lon, lat)
    return lon, lat


def render(camera, terrain, texture, step=16):
    """Pixels (uint8, shape (height, width)) of one image."""
    from scipy.ndimage import map_coordinates

    w, ht = camera.width, camera.height
    cs = np.unique(np.r_[np.arange(0, w, step), w - 1]).astype(float)
    rs = np.unique(np.r_[np.arange(0, ht, step), ht - 1]).astype(float)
    S, L = np.meshgrid(cs, rs)
    lon, lat = trace_on_terrain(camera, terrain, S.ravel(), L.ravel())
    lon = lon.reshape(S.shape)
    lat = lat.reshape(S.shape)
    out = np.empty((ht, w), dtype=np.uint8)
    cols = np.interp(np.arange(w), cs, np.arange(cs.size))
    for r0 in range(0, ht, 256):
        rows = np.interp(np.arange(r0, min(ht, r0 + 256)), rs, np.arange(rs.size))
        R, C = np.meshgrid(rows, cols, indexing="ij")
        glon = map_coordinates(lon, [R.ravel(), C.ravel()], order=1)
        glat = map_coordinates(lat, [R.ravel(), C.ravel()], order=1)
        out[r0:r0 + rows.size] = texture.value(glon, glat).reshape(R.shape).astype(np.uint8)
    return out
