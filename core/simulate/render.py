"""Rendering a textured ground into simulated images (for orthorectification
tests): each pixel's line of sight is traced onto the true terrain with the
true camera, and a seeded analytic texture is evaluated there.

Lines of sight are traced on a coarse grid of pixels and the ground positions
interpolated in between (the mapping is smooth at that scale); the texture is
evaluated at every pixel.
"""

from __future__ import annotations

import numpy as np

from ..geometry import detmath as dm
from ..geometry.geodesy import metres_per_degree


def _hash01(ix, iy, seed):
    """Uniform values in [0, 1) hashed from integer lattice coordinates
    (int64 arrays) and a seed: deterministic, no state, any extent."""
    with np.errstate(over="ignore"):
        h = (ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ \
            (iy.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)) ^ \
            np.uint64((seed * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
        h ^= h >> np.uint64(33)
        h *= np.uint64(0xFF51AFD7ED558CCD)
        h ^= h >> np.uint64(33)
        h *= np.uint64(0xC4CEB9FE1A85EC53)
        h ^= h >> np.uint64(33)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


class Texture:
    """A seeded ground texture, values 0-255, in local metres around
    (lon0, lat0), in which features can be found and matched without
    ambiguity: value noise in octaves from 8 m to 512 m (fields, soil,
    relief shading), random rectangular objects of 6-40 m (buildings,
    plots) on a 48 m lattice, and narrow dark lines (roads) on a 400 m
    lattice. Nothing in it repeats."""

    def __init__(self, lon0, lat0, seed, octaves=(8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0)):
        self.lon0, self.lat0 = lon0, lat0
        self.mx, self.my = metres_per_degree(lat0)
        self.seed = int(seed)
        self.octaves = tuple(octaves)

    def _noise(self, x, y, d, k):
        gx, gy = x / d, y / d
        ix, iy = np.floor(gx), np.floor(gy)
        fx, fy = gx - ix, gy - iy
        fx = fx * fx * (3 - 2 * fx)
        fy = fy * fy * (3 - 2 * fy)
        ix, iy = ix.astype(np.int64), iy.astype(np.int64)
        sd = self.seed * 131 + k
        v00, v10 = _hash01(ix, iy, sd), _hash01(ix + 1, iy, sd)
        v01, v11 = _hash01(ix, iy + 1, sd), _hash01(ix + 1, iy + 1, sd)
        return (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy - 0.5

    #: Objects: a rectangle in some cells of a lattice (metres).
    CELL = 48.0
    #: Roads: dark bands of ROAD_WIDTH metres along a lattice of ROAD metres.
    ROAD = 400.0
    ROAD_WIDTH = 8.0

    def _local(self, lon, lat):
        """Local metres (east, north) of lon, lat (degrees)."""
        return ((np.asarray(lon, dtype=float) - self.lon0) * self.mx,
                (np.asarray(lat, dtype=float) - self.lat0) * self.my)

    def _fields(self, x, y):
        """The smooth part of the texture (value noise in octaves, clipped to
        0-255) at local metres x, y."""
        v = np.zeros(np.shape(x))
        norm = 0.0
        for k, d in enumerate(self.octaves):
            a = d ** 0.5
            v += a * self._noise(x, y, d, k)
            norm += a
        return np.clip(128.0 + 300.0 * v / norm, 0, 255)

    def _object(self, cx, cy):
        """The rectangle of lattice cell (cx, cy) (int64 arrays): whether the
        cell has one, its centre, half sides (metres) and grey level."""
        cell = self.CELL
        u = [_hash01(cx, cy, self.seed * 7 + j) for j in range(5)]
        half_w, half_h = 3.0 + 17.0 * u[1], 3.0 + 17.0 * u[2]
        ox = (cx + 0.5) * cell + (u[3] - 0.5) * (cell - 2 * half_w)
        oy = (cy + 0.5) * cell + (u[4] - 0.5) * (cell - 2 * half_h)
        level = 40.0 + 180.0 * _hash01(cx, cy, self.seed * 7 + 9)
        return u[0] < 0.45, ox, oy, half_w, half_h, level

    def _road_offset(self, y):
        """How far (metres) the roads of the band of rows holding y are moved
        east."""
        return 37.0 * _hash01(np.floor(y / self.ROAD).astype(np.int64),
                              np.zeros(np.shape(y), dtype=np.int64), self.seed + 3)

    def value(self, lon, lat):
        """The texture (grey levels 0-255) at points lon, lat (degrees)."""
        x, y = self._local(lon, lat)
        v = self._fields(x, y)
        cx = np.floor(x / self.CELL).astype(np.int64)
        cy = np.floor(y / self.CELL).astype(np.int64)
        has, ox, oy, half_w, half_h, level = self._object(cx, cy)
        inside = has & (np.abs(x - ox) < half_w) & (np.abs(y - oy) < half_h)
        v = np.where(inside, level, v)
        rx = np.abs(((x + self._road_offset(y)) % self.ROAD) - self.ROAD / 2)
        return np.where(rx > self.ROAD / 2 - self.ROAD_WIDTH / 2, 60.0, v)

    def mean(self, lon, lat, side):
        """The mean of the texture (grey levels) over squares of ``side``
        metres (at most a lattice cell) centred at lon, lat (degrees), sides
        along east and north: what a sensor integrating the square records.

        The objects' and roads' edges enter by the area they cover (exact
        for a square that holds no road and object corner together: their
        covers are combined as if independent), the smooth fields by their
        value at the centre (their finest octave is several times larger
        than the squares this is used for). Point samples of the edges
        would put each edge on the sample grid, up to half a sample off.
        """
        if side > self.CELL:
            raise ValueError(f"Texture.mean: side {side} m is larger than the object "
                             f"lattice's {self.CELL} m.")
        x, y = self._local(lon, lat)
        half = 0.5 * side
        area = side * side
        fields = self._fields(x, y)
        cover = np.zeros(np.shape(x))
        objects = np.zeros(np.shape(x))
        c0 = np.floor((x - half) / self.CELL).astype(np.int64)
        r0 = np.floor((y - half) / self.CELL).astype(np.int64)
        for dc in (0, 1):
            for dr in (0, 1):
                has, ox, oy, half_w, half_h, level = self._object(c0 + dc, r0 + dr)
                wx = np.minimum(x + half, ox + half_w) - np.maximum(x - half, ox - half_w)
                wy = np.minimum(y + half, oy + half_h) - np.maximum(y - half, oy - half_h)
                f = np.where(has, np.clip(wx, 0, None) * np.clip(wy, 0, None), 0.0) / area
                cover += f
                objects += f * level
        # The road nearest to the square's centre, in its band of rows.
        xr = x + self._road_offset(y)
        centre = np.round(xr / self.ROAD) * self.ROAD
        w = self.ROAD_WIDTH / 2
        road = np.clip(np.minimum(xr + half, centre + w) - np.maximum(xr - half, centre - w),
                       0, None) / side
        return road * 60.0 + (1.0 - road) * (objects + (1.0 - cover) * fields)


def radiometry(image_id, pass_name, seed):
    """Gain and offset of one acquisition (date): the same ground looks
    different between passes (gain 0.8-1.25, offset -20..+20 grey levels)."""
    u = _hash01(np.array([abs(hash_text(pass_name))]), np.array([1]), seed)[0]
    w = _hash01(np.array([abs(hash_text(pass_name))]), np.array([2]), seed)[0]
    return 0.8 + 0.45 * u, -20.0 + 40.0 * w


def hash_text(text):
    """A stable integer of a text (Python's hash() is salted per process)."""
    h = 1469598103934665603
    for ch in str(text).encode("utf-8"):
        h = ((h ^ ch) * 1099511628211) & 0x7FFFFFFFFFFFFFFF
    return h


def trace_on_terrain(camera, terrain, sample, line, iterations=12):
    """Ground positions (degrees) where pixels' lines of sight meet the true
    terrain (fixed-point on the height, fine for the presets' slopes)."""
    h = np.full(np.shape(sample), terrain.base)
    lon = lat = None
    for _ in range(iterations):
        lon, lat = camera.image_to_ground(sample, line, h)
        h = terrain.height(lon, lat)
    return lon, lat


def render(camera, terrain, texture, step=16, gain=1.0, offset=0.0, with_truth=False):
    """Pixels (uint8, shape (height, width)) of one image; ``gain`` and
    ``offset`` are the acquisition's radiometry.

    Every ``step`` pixels (and at the last column and row) the line of sight
    is traced onto the true terrain; a pixel's ground point is the bilinear
    interpolation of these nodes, and its value the texture there. With
    ``with_truth`` also returns that truth as :class:`PixelTruth`."""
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
        val = texture.value(glon, glat) * gain + offset
        out[r0:r0 + rows.size] = np.clip(val, 0, 255).reshape(R.shape).astype(np.uint8)
    if with_truth:
        return out, PixelTruth(cs, rs, lon, lat)
    return out


class PixelTruth:
    """The ground point of every rendered pixel: lon, lat (degrees) at node
    samples ``cs`` and lines ``rs`` (pixels, RPC convention), bilinear in
    between, exactly as the pixels were rendered. Heights are not stored:
    the ground point lies on the simulator's true terrain."""

    def __init__(self, cs, rs, lon, lat):
        self.cs, self.rs = np.asarray(cs, float), np.asarray(rs, float)
        self.lon, self.lat = np.asarray(lon, float), np.asarray(lat, float)

    def ground(self, sample, line):
        """lon, lat (degrees) of image points (pixels, RPC convention)."""
        from scipy.ndimage import map_coordinates
        c = np.interp(np.ravel(sample), self.cs, np.arange(self.cs.size))
        r = np.interp(np.ravel(line), self.rs, np.arange(self.rs.size))
        return (map_coordinates(self.lon, [r, c], order=1),
                map_coordinates(self.lat, [r, c], order=1))

    def pixel(self, lon, lat, iterations=6):
        """sample, line (pixels) whose ground point is (lon, lat): Newton
        iterations on the bilinear mapping from the nearest node."""
        lon, lat = np.ravel(lon).astype(float), np.ravel(lat).astype(float)
        d = (self.lon.ravel()[None, :] - lon[:, None]) ** 2 + \
            (self.lat.ravel()[None, :] - lat[:, None]) ** 2
        k = np.argmin(d, axis=1)
        s = self.cs[k % self.cs.size]
        l = self.rs[k // self.cs.size]
        h = 0.25
        for _ in range(iterations):
            g0 = np.stack(self.ground(s, l))
            gs = (np.stack(self.ground(s + h, l)) - np.stack(self.ground(s - h, l))) / (2 * h)
            gl = (np.stack(self.ground(s, l + h)) - np.stack(self.ground(s, l - h))) / (2 * h)
            J = np.stack([gs, gl], axis=-1).transpose(1, 0, 2)           # (N, 2, 2)
            f = (g0 - np.stack([lon, lat])).T[:, :, None]
            step = np.linalg.solve(J, f)[:, :, 0]
            s, l = s - step[:, 0], l - step[:, 1]
        return s, l

    def write(self, path, image_id):
        """A two-band float64 GeoTIFF (lon, lat at the nodes) whose metadata
        give the nodes' samples and lines (TRUTH_SAMPLES, TRUTH_LINES)."""
        from osgeo import gdal
        ds = gdal.GetDriverByName("GTiff").Create(path, self.cs.size, self.rs.size, 2,
                                                  gdal.GDT_Float64, options=["COMPRESS=DEFLATE"])
        ds.SetMetadata({"IMAGE_ID": image_id,
                        "TRUTH_SAMPLES": " ".join(f"{v:g}" for v in self.cs),
                        "TRUTH_LINES": " ".join(f"{v:g}" for v in self.rs),
                        "CONTENT": "ground point of each rendered pixel on the true terrain: "
                                   "band 1 longitude, band 2 latitude (degrees, WGS84) at the "
                                   "node pixels (RPC convention), bilinear in between"})
        for b, v in ((1, self.lon), (2, self.lat)):
            ds.GetRasterBand(b).WriteArray(v)
        ds.FlushCache()
        ds = None

    @classmethod
    def read(cls, path):
        from osgeo import gdal
        ds = gdal.Open(path)
        md = ds.GetMetadata()
        return cls([float(v) for v in md["TRUTH_SAMPLES"].split()],
                   [float(v) for v in md["TRUTH_LINES"].split()],
                   ds.GetRasterBand(1).ReadAsArray(), ds.GetRasterBand(2).ReadAsArray())


def render_orthoimage(texture, x0, y0, gsd, width, height, to_lonlat, gain=1.0, offset=0.0,
                      gamma=1.0, noise=0.0, seed=0):
    """A true orthoimage of ``texture`` (uint8, shape (height, width)): pixel
    (c, r) covers the square of side ``gsd`` (metres of a projected CRS)
    whose top-left corner is (x0 + c gsd, y0 - r gsd), and holds the mean of
    the texture over it (:meth:`Texture.mean` over squares at most 2.5 m
    wide, as a sensor integrates its pixel), then the date's radiometry: a ``gamma`` curve,
    ``gain`` and ``offset`` (grey levels) and seeded Gaussian ``noise``
    (grey levels, sigma). ``to_lonlat(x, y)`` gives degrees (WGS84)."""
    q = max(1, int(np.ceil(gsd / 2.5)))
    sub = (np.arange(q) + 0.5) / q
    out = np.empty((height, width), dtype=np.uint8)
    rng = np.random.default_rng(seed)
    for r0 in range(0, height, 128):
        rows = np.arange(r0, min(height, r0 + 128))
        acc = np.zeros((rows.size, width))
        for a in sub:
            for b in sub:
                X, Y = np.meshgrid(x0 + (np.arange(width) + a) * gsd, y0 - (rows + b) * gsd)
                lon, lat = to_lonlat(X, Y)
                acc += texture.mean(lon, lat, gsd / q)
        v = 255.0 * (np.clip(acc / (q * q), 0, 255) / 255.0) ** gamma * gain + offset
        v += rng.normal(0.0, noise, v.shape) if noise > 0 else 0.0
        out[rows] = np.clip(np.round(v), 0, 255).astype(np.uint8)
    return out
