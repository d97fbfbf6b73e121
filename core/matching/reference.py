"""Ground control from a reference orthoimage and a DEM.

A georeferenced raster of the area (an orthophoto, a Sentinel-2 band, an
earlier orthorectified scene: any CRS, any resolution, any radiometry)
gives the plane position of ground points, the DEM their height; the
images' pixels of those points are found by matching each image against
the reference. The points are a grid of nodes over the images' footprints
on the reference (about ``points_per_image`` nodes per image), each
matched in every image that sees it:

1. Around the node, the reference and the image are both resampled onto
   one local grid of the reference's CRS axes, at the coarser of the two
   GSDs (the finer one low-passed first): the reference through its
   geotransform, the image through its RPC and the DEM. The two patches
   then differ only by the image's bias (a shift within ``max_shift_m``),
   the parallax of the DEM's error, and radiometry.
2. The match is the peak of the normalised cross-correlation of the two
   patches' gradients (offset and gain do not change it; seasonal and
   sensor differences change gradients less than grey levels), searched
   over the shift radius; it must stand out from the patch's second peak.
   Where no peak does, the reference's contrast is taken as inverted (snow,
   another band: the gradients' signs flip) and the lowest correlation is
   searched the same way.
3. Per image, the matches must follow one affine map from the predicted to
   the found pixels, each free to slide along the direction in which a
   height error of the DEM moves it (the pair matcher's geometric check,
   :func:`tiepoints._bias_inliers`).
4. A second correlation on a grid re-centred on the first peak refines the
   offset to sub-pixel (parabola through the peak).

A search radius of more than ``pyramid_cells`` cells is first searched on
a coarser grid (cells ``f`` times larger, the radius ``pyramid_cells``
coarse cells, both patches low-passed to it) at every node of the image:
the median offset of the clear coarse peaks is the image's approximate
shift, and each node is then searched as above within ``pyramid_cells`` / 4
cells of it (the whole radius again where fewer than three coarse peaks
are clear). The cost grows with the patch's area, not with the square of
the radius.

Pixels are in the RPC convention (centre of the first pixel = (0, 0));
lon, lat in degrees (WGS84), heights in metres above the WGS84 ellipsoid;
GSDs and sigmas in metres on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from .. import checks
from ..errors import CancelledError, MeasurementError, ReferenceImageError, SettingsError
from ..geometry.geodesy import metres_per_degree, transform_arrays
from ..geometry.raytrace import trace
from ..geometry.rpc import RpcModel
from .tiepoints import ImagePixels, _bias_inliers, _cv2, footprint, parabola_peak

#: Image-grid spacing (in working cells) at which the RPC and the DEM are
#: evaluated; the mapping is bilinear in between (it is smooth at that scale).
LATTICE = 4


@dataclass(frozen=True)
class ReferenceSettings:
    """Settings of the matching against a reference.

    Attributes
    ----------
    max_shift_m : float
        Search radius (metres on the ground) around the RPC prediction: the
        vendor's absolute error.
    points_per_image : int
        Target number of grid nodes per image.
    patch : int
        Half size of the correlation patch (working cells).
    min_score : float
        Smallest gradient correlation accepted.
    min_margin : float
        How far (correlation) the peak must stand above the patch's second
        peak (at least two cells away): repetitive or flat ground has none.
    ransac_cells : float
        Largest distance to an image's affine bias for an inlier, in working
        cells (converted to the image's pixels).
    dem_error_m : float
        Largest DEM height error (metres) the geometric check allows for.
    reference_accuracy_m : float
        Stated plane accuracy of the reference (metres, one sigma); the
        points' plane sigma is its combination with the reference's GSD.
    dem_sigma_m : float
        Height sigma (metres) of the DEM, the points' height sigma.
    pyramid_cells : int
        Largest search radius (cells) searched on the matching grid at
        once; larger ones go through a coarser grid first.
    """

    max_shift_m: float = 50.0
    points_per_image: int = 100
    patch: int = 12
    min_score: float = 0.4
    min_margin: float = 0.05
    ransac_cells: float = 1.5
    dem_error_m: float = 30.0
    reference_accuracy_m: float = 0.0
    dem_sigma_m: float = 5.0
    pyramid_cells: int = 64

    def __post_init__(self):
        checks.positive_number(self, "max_shift_m")
        checks.positive_integer(self, "points_per_image")
        checks.positive_integer(self, "patch")
        checks.fraction(self, "min_score")
        checks.fraction(self, "min_margin")
        checks.positive_number(self, "ransac_cells")
        checks.non_negative_number(self, "dem_error_m")
        checks.non_negative_number(self, "reference_accuracy_m")
        checks.positive_number(self, "dem_sigma_m")
        checks.positive_integer(self, "pyramid_cells")


@dataclass(frozen=True)
class ImageReport:
    """What matching one image against the reference gave.

    ``cells``: grid nodes whose search area lies inside the image;
    ``nodata``: of them, those where the reference has nodata;
    ``no_match``: those with no clear correlation peak (too little texture,
    changed ground, clouds); ``candidates``: the peaks kept; ``kept``: those
    that passed the geometric check; ``inverted``: of these, those matched
    with inverted contrast. ``gsd_image``, ``gsd_work``: the image's GSD
    and the matching grid's (metres); ``tol_px``: the geometric check's
    tolerance (pixels)."""

    image_id: str
    cells: int
    nodata: int
    no_match: int
    candidates: int
    kept: int
    gsd_image: float
    gsd_work: float
    tol_px: float
    inverted: int = 0


@dataclass(frozen=True)
class ReferenceGcps:
    """Ground control from a reference: the points and their measurements.

    Attributes
    ----------
    point_id : ndarray of str, shape (P,)
    lon, lat : ndarray, shape (P,)
        From the reference (degrees, WGS84).
    h : ndarray, shape (P,)
        From the DEM (metres above the WGS84 ellipsoid).
    score : ndarray, shape (P,)
        Best gradient correlation of the point's measurements.
    sigma_plane, sigma_height : ndarray, shape (P,)
        A-priori sigmas (metres): the reference's GSD combined with its
        stated accuracy; the DEM's sigma.
    n_images : ndarray of int, shape (P,)
    meas_point_id, meas_image_id : ndarray of str, shape (M,)
    sample, line : ndarray, shape (M,)
        Pixels, RPC convention.
    meas_score : ndarray, shape (M,)
    reports : tuple of ImageReport
    reference_gsd : float
        Metres.
    warnings : tuple of str
        Data anomalies (images outside the reference, little texture).
    """

    point_id: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    score: np.ndarray
    sigma_plane: np.ndarray
    sigma_height: np.ndarray
    n_images: np.ndarray
    meas_point_id: np.ndarray
    meas_image_id: np.ndarray
    sample: np.ndarray
    line: np.ndarray
    meas_score: np.ndarray
    reports: tuple
    reference_gsd: float
    warnings: tuple


class ReferenceRaster:
    """One band of a georeferenced raster, read through GDAL, with the
    transforms between its CRS and lon, lat (degrees, WGS84).

    Its grey levels are the band's values, or for a band of palette indices
    the palette's luminance; pixels that are the band's nodata, or masked by
    an alpha band or a mask, are nodata. Metres per CRS unit are measured
    on the ground at the raster's centre, so that a projection's scale
    (Web Mercator's 1 / cos(lat)) and its unit (feet) are taken into
    account.

    Raises :class:`ReferenceImageError` for a raster that cannot be read,
    has no CRS or no geotransform, is rotated, or holds only nodata."""

    def __init__(self, path: str, band: int = 1):
        from osgeo import gdal
        from pyproj import CRS, Transformer
        gdal.UseExceptions()
        try:
            self.ds = gdal.Open(path)
        except RuntimeError as exc:
            raise ReferenceImageError(f"Reference {path} cannot be read: {exc}") from None
        self.path = path
        wkt = self.ds.GetProjection()
        gt = self.ds.GetGeoTransform(can_return_null=True)
        if not wkt or gt is None:
            raise ReferenceImageError(
                f"Reference {path} has no CRS or no geotransform: it must be a georeferenced "
                "orthoimage (set its CRS, e.g. with GDAL's gdal_edit.py -a_srs).")
        if gt[2] != 0 or gt[4] != 0:
            raise ReferenceImageError(f"Reference {path}: rotated geotransforms are not "
                                      "supported; warp it north-up first.")
        if band < 1 or band > self.ds.RasterCount:
            raise ReferenceImageError(f"Reference {path} has no band {band}.")
        self.gt = gt
        self.band = self.ds.GetRasterBand(band)
        if self.band.GetColorInterpretation() == gdal.GCI_AlphaBand:
            raise ReferenceImageError(
                f"Reference {path}: band {band} is its alpha (transparency) band, not grey "
                "levels: choose another band (REFERENCE_BAND).")
        self.nodata = self.band.GetNoDataValue()
        self._lut = _palette_luminance(self.band)
        flags = self.band.GetMaskFlags()
        self._mask = self.band.GetMaskBand() \
            if flags & (gdal.GMF_ALPHA | gdal.GMF_PER_DATASET) else None
        self.width, self.height = self.ds.RasterXSize, self.ds.RasterYSize
        crs = CRS.from_wkt(wkt)
        horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
        self.geographic = horizontal.is_geographic
        self._to_xy = Transformer.from_crs("EPSG:4326", horizontal, always_xy=True)
        self._to_lonlat = Transformer.from_crs(horizontal, "EPSG:4326", always_xy=True)
        self._scale = None if self.geographic else self._ground_scale()
        cols = np.r_[np.linspace(0, self.width, 21), np.full(21, self.width),
                     np.linspace(self.width, 0, 21), np.zeros(21)]
        rows = np.r_[np.zeros(21), np.linspace(0, self.height, 21),
                     np.full(21, self.height), np.linspace(self.height, 0, 21)]
        lon, lat = self.lonlat(gt[0] + cols * gt[1], gt[3] + rows * gt[5])
        self.bounds_lonlat = (float(np.nanmin(lon)), float(np.nanmin(lat)),
                              float(np.nanmax(lon)), float(np.nanmax(lat)))
        mx, my = self.metres_per_unit(0.5 * (self.bounds_lonlat[1] + self.bounds_lonlat[3]))
        #: Ground sampling distance (metres): the geometric mean of the axes'.
        self.gsd = float(math.sqrt(abs(gt[1]) * mx * abs(gt[5]) * my))
        scale = max(1, int(max(self.width, self.height) // 1024))
        small = self._read(0, 0, self.width, self.height, max(1, self.width // scale),
                           max(1, self.height // scale))
        if not np.isfinite(small).any():
            raise ReferenceImageError(f"Reference {path} holds only nodata (band {band}).")

    def _ground_scale(self):
        """Metres on the ground per CRS unit along x and y at the raster's
        centre, from the lon, lat of points one pixel either side of it."""
        gt = self.gt
        xc, yc = gt[0] + 0.5 * self.width * gt[1], gt[3] + 0.5 * self.height * gt[5]
        dx, dy = abs(gt[1]), abs(gt[5])
        lon, lat = self.lonlat(np.array([xc - dx, xc + dx, xc, xc]),
                               np.array([yc, yc, yc - dy, yc + dy]))
        mx, my = metres_per_degree(float(np.mean(lat)))
        along_x = math.hypot((lon[1] - lon[0]) * mx, (lat[1] - lat[0]) * my) / (2 * dx)
        along_y = math.hypot((lon[3] - lon[2]) * mx, (lat[3] - lat[2]) * my) / (2 * dy)
        return float(along_x), float(along_y)

    def metres_per_unit(self, lat):
        """Metres on the ground per CRS unit along x and y at latitude
        ``lat`` (degrees; a projected CRS's are those at the raster's
        centre)."""
        if self.geographic:
            mx, my = metres_per_degree(np.asarray(lat, dtype=float))
            return float(mx), float(my)
        return self._scale

    def xy(self, lon, lat):
        """Reference CRS coordinates of lon, lat (degrees)."""
        return transform_arrays(self._to_xy, lon, lat)

    def lonlat(self, x, y):
        """lon, lat (degrees) of reference CRS coordinates."""
        return transform_arrays(self._to_lonlat, x, y)

    def _read(self, c0, r0, w, h, buf_w=None, buf_h=None):
        """Grey levels (float32) of the window, read into ``buf_w`` x
        ``buf_h`` (default: its size); NaN at nodata and where masked."""
        size = dict(buf_xsize=int(buf_w or w), buf_ysize=int(buf_h or h))
        raw = self.band.ReadAsArray(int(c0), int(r0), int(w), int(h), **size)
        ok = np.isfinite(raw) if raw.dtype.kind == "f" else np.ones(raw.shape, bool)
        if self.nodata is not None:
            ok &= raw != self.nodata
        if self._mask is not None:
            ok &= self._mask.ReadAsArray(int(c0), int(r0), int(w), int(h), **size) > 0
        a = self._lut[np.clip(raw, 0, self._lut.size - 1).astype(int)] \
            if self._lut is not None else raw.astype(np.float32)
        a[~ok] = np.nan
        return a

    def window(self, c0: int, r0: int, w: int, h: int):
        """Float pixels of the window (NaN at nodata) and its origin, or
        None where the window leaves the raster."""
        if c0 < 0 or r0 < 0 or c0 + w > self.width or r0 + h > self.height:
            return None
        return self._read(c0, r0, w, h)

    def patch(self, cv2, x, y, blur):
        """The reference resampled at CRS coordinates ``x, y`` (2-D grids),
        low-passed by a Gaussian of ``blur`` reference pixels first; None
        at nodata or off the raster."""
        c = (x - self.gt[0]) / self.gt[1] - 0.5
        r = (y - self.gt[3]) / self.gt[5] - 0.5
        m = int(math.ceil(3 * blur)) + 2
        c0, r0 = int(math.floor(c.min())) - m, int(math.floor(r.min())) - m
        a = self.window(c0, r0, int(math.ceil(c.max())) - c0 + m + 1,
                        int(math.ceil(r.max())) - r0 + m + 1)
        if a is None or not np.isfinite(a).all():
            return None
        if blur > 0.3:
            a = cv2.GaussianBlur(a, (0, 0), blur)
        return cv2.remap(a, (c - c0).astype(np.float32), (r - r0).astype(np.float32),
                         cv2.INTER_LINEAR)


def _palette_luminance(band):
    """Grey level (float32, indexed by palette entry) of a band of palette
    indices: the luminance 0.299 R + 0.587 G + 0.114 B of each colour; None
    for a band of values."""
    from osgeo import gdal
    table = band.GetColorTable()
    if band.GetColorInterpretation() != gdal.GCI_PaletteIndex or table is None:
        return None
    rgb = np.array([table.GetColorEntry(k)[:3] for k in range(table.GetCount())], float)
    return (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.float32)


def _box_blur_sigma(factor):
    """Gaussian sigma (input pixels) that widens a pixel's box response to
    ``factor`` pixels (variances of boxes add: (f^2 - 1) / 12)."""
    return math.sqrt(max(factor * factor - 1.0, 0.0) / 12.0)


def _gradients(cv2, a):
    """Two-channel float32 image of the x and y gradients of ``a``, one
    cell smaller on every side (the Sobel kernel's reach)."""
    gx = cv2.Sobel(a, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(a, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.merge([gx[1:-1, 1:-1], gy[1:-1, 1:-1]])


def _second_peak(score, y, x, gap=2):
    """Highest correlation at least ``gap`` cells from the peak (y, x)."""
    s = score.copy()
    s[max(0, y - gap):y + gap + 1, max(0, x - gap):x + gap + 1] = -1.0
    return float(s.max()) if s.size else -1.0


class _ImageSide:
    """One image seen through its RPC and the DEM on a reference grid."""

    def __init__(self, rpc: RpcModel, pixels: ImagePixels, dem, ref: ReferenceRaster,
                 gsd_image: float, gsd_work: float):
        self.rpc, self.pixels, self.dem, self.ref = rpc, pixels, dem, ref
        self.gsd_image, self.gsd_work = gsd_image, gsd_work
        self.blur = _box_blur_sigma(gsd_work / gsd_image)

    def ground_to_pixel(self, x, y):
        """Image pixels (RPC convention) of reference CRS points ``x, y`` on
        the DEM (its median height off its cover)."""
        lon, lat = self.ref.lonlat(x, y)
        h = self.dem.sample(lon, lat)
        h = np.where(np.isfinite(h), h, self.dem.fallback_height)
        return self.rpc.project(lon, lat, h)

    def patch(self, cv2, x0, y0, dx, dy, n, blur=None):
        """The image resampled on the grid x0 + u dx, y0 - v dy (u, v in
        -n..n cells), low-passed by ``blur`` image pixels (default: to the
        matching grid), and which of its cells fall inside the image
        (boolean, same shape); None where none does."""
        blur = self.blur if blur is None else blur
        from scipy.ndimage import map_coordinates
        k = np.unique(np.r_[np.arange(0, 2 * n + 1, LATTICE), 2 * n]).astype(float)
        U, V = np.meshgrid(k - n, k - n)
        s, l = self.ground_to_pixel(x0 + U * dx, y0 - V * dy)
        full = np.arange(2 * n + 1, dtype=float)
        idx = np.interp(full, k, np.arange(k.size))
        R, C = np.meshgrid(idx, idx, indexing="ij")
        S = map_coordinates(s, [R, C], order=1)
        L = map_coordinates(l, [R, C], order=1)
        w, h = self.pixels.width, self.pixels.height
        with np.errstate(invalid="ignore"):
            inside = (S >= 0) & (S <= w - 1) & (L >= 0) & (L <= h - 1)
        if not inside.any():
            return None
        m = int(math.ceil(3 * blur)) + 2
        c0 = max(0, int(math.floor(S[inside].min())) - m)
        r0 = max(0, int(math.floor(L[inside].min())) - m)
        c1 = min(w, int(math.ceil(S[inside].max())) + m + 1)
        r1 = min(h, int(math.ceil(L[inside].max())) + m + 1)
        a = self.pixels.band.ReadAsArray(c0, r0, c1 - c0, r1 - r0).astype(np.float32)
        if blur > 0.3:
            a = cv2.GaussianBlur(a, (0, 0), blur)
        S = np.where(inside, S, c0)
        L = np.where(inside, L, r0)
        out = cv2.remap(a, (S - c0).astype(np.float32), (L - r0).astype(np.float32),
                        cv2.INTER_LINEAR)
        return out, inside


def _window_sums(mask, th, tw):
    """Sum of ``mask`` over every window of th x tw cells, by its top-left
    cell: shape (rows - th + 1, cols - tw + 1)."""
    c = np.pad(np.cumsum(np.cumsum(mask.astype(np.int64), axis=0), axis=1), ((1, 0), (1, 0)))
    return c[th:, tw:] - c[:-th, tw:] - c[th:, :-tw] + c[:-th, :-tw]


def _correlate(cv2, search, inside, template, sign=1.0):
    """Gradient correlation of ``template`` over ``search`` (both grey
    patches one cell larger than used on every side; ``inside``: the
    search cells that hold image pixels), times ``sign`` (-1: the template's
    contrast inverted): the peak's offset (cells, x right and y down,
    sub-pixel), its score and the second peak's. Only offsets whose window
    lies inside the image count; None when the peak lies on the rim of
    those."""
    grey = np.where(inside, search, float(search[inside].mean())).astype(np.float32)
    # The gradients of a cell need its neighbours inside too.
    ok = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8),
                   borderType=cv2.BORDER_CONSTANT, borderValue=0)[1:-1, 1:-1]
    tg = _gradients(cv2, template)
    score = sign * cv2.matchTemplate(_gradients(cv2, grey), tg, cv2.TM_CCOEFF_NORMED)
    score[_window_sums(ok == 0, tg.shape[0], tg.shape[1]) > 0] = -1.0
    y, x = np.unravel_index(int(np.argmax(score)), score.shape)
    if not (0 < y < score.shape[0] - 1 and 0 < x < score.shape[1] - 1) or \
            min(score[y - 1, x], score[y + 1, x], score[y, x - 1], score[y, x + 1]) <= -1.0:
        return None
    r = (score.shape[0] - 1) // 2
    dx, dy = parabola_peak(score, y, x)
    return x - r + dx, y - r + dy, float(score[y, x]), _second_peak(score, y, x)


def _image_gsd(rpc: RpcModel, dem) -> float:
    """Ground sampling distance (metres) at the image's centre: the square
    root of the ground area of one pixel there, on the DEM."""
    w, h = (rpc.width or 2 * abs(rpc.samp_scale)), (rpc.height or 2 * abs(rpc.line_scale))
    s = np.array([w / 2, w / 2 + 10.0, w / 2])
    l = np.array([h / 2, h / 2, h / 2 + 10.0])
    t = trace(rpc, s, l, dem)
    if not t.ok.all():
        loc = rpc.localize(s, l, np.full(3, dem.fallback_height))
        lon, lat = loc.lon, loc.lat
    else:
        lon, lat = t.lon, t.lat
    mx, my = metres_per_degree(lat[0])
    a = np.array([(lon[1] - lon[0]) * mx, (lat[1] - lat[0]) * my]) / 10.0
    b = np.array([(lon[2] - lon[0]) * mx, (lat[2] - lat[0]) * my]) / 10.0
    return float(math.sqrt(abs(a[0] * b[1] - a[1] * b[0])))


def _nodes(models, dem, ref: ReferenceRaster, gsds, points_per_image, min_spacing=0.0):
    """Grid nodes (reference CRS x, y arrays) over the images' footprints on
    the reference, spaced so that an image holds about ``points_per_image``
    of them but no closer than ``min_spacing`` (metres); the images whose
    footprint misses the reference; and the nodes per image that spacing
    allows where it binds (else None)."""
    boxes, missing = [], []
    b = ref.bounds_lonlat
    for i, m in models.items():
        lon, lat = footprint(m, dem)
        if not lon.size or lon.max() < b[0] or lon.min() > b[2] or lat.max() < b[1] or \
                lat.min() > b[3]:
            missing.append(i)
            continue
        x, y = ref.xy(lon, lat)
        boxes.append((x.min(), y.min(), x.max(), y.max()))
    if not boxes:
        return None, None, missing, None
    areas = [(m.width or 1) * (m.height or 1) * gsds[i] ** 2 for i, m in models.items()
             if i not in missing]
    spacing = math.sqrt(float(np.mean(areas)) / points_per_image)
    allowed = None
    if spacing < min_spacing:
        spacing = min_spacing
        allowed = max(1, int(float(np.mean(areas)) / spacing ** 2))
    box = np.array(boxes)
    lat_c = 0.5 * (b[1] + b[3])
    mx, my = ref.metres_per_unit(lat_c)
    gt = ref.gt
    rx = sorted((gt[0], gt[0] + ref.width * gt[1]))
    ry = sorted((gt[3], gt[3] + ref.height * gt[5]))
    x0, x1 = max(box[:, 0].min(), rx[0]), min(box[:, 2].max(), rx[1])
    y0, y1 = max(box[:, 1].min(), ry[0]), min(box[:, 3].max(), ry[1])
    if x1 <= x0 or y1 <= y0:
        return None, None, missing, None
    sx, sy = spacing / mx, spacing / my
    xs = x0 + sx * (0.5 + np.arange(max(1, int((x1 - x0) / sx))))
    ys = y1 - sy * (0.5 + np.arange(max(1, int((y1 - y0) / sy))))
    X, Y = np.meshgrid(xs, ys)
    return X.ravel(), Y.ravel(), missing, allowed


def match_reference(models: Dict[str, RpcModel], sources: Dict[str, str], reference: str, dem,
                    settings: ReferenceSettings = ReferenceSettings(), band: int = 1,
                    progress: Optional[Callable[[float], bool]] = None) -> ReferenceGcps:
    """Ground control points of a block from a reference orthoimage
    (module docstring).

    Parameters
    ----------
    models : dict image_id -> RpcModel
    sources : dict image_id -> path of the raster with the image's pixels
    reference : str
        Path of the georeferenced reference raster (any CRS); ``band`` is used.
    dem : Dem
        Heights in metres above the WGS84 ellipsoid.
    progress : callable(fraction) -> bool, optional
        Polled once per grid node; True cancels (CancelledError).

    Raises
    ------
    ReferenceImageError
        The reference is unreadable, has no CRS, holds only nodata, or
        overlaps none of the images.
    MeasurementError
        No point was matched in any image.
    """
    cv2 = _cv2()
    ref = ReferenceRaster(reference, band)
    gsds = {i: _image_gsd(m, dem) for i, m in models.items()}
    sized = [max(m.width, m.height) * gsds[i] for i, m in models.items() if m.width and m.height]
    extent = max(sized) if sized else math.inf
    if settings.max_shift_m > extent:
        raise SettingsError(
            f"The search radius max_shift_m (MAX_SHIFT_M) of {settings.max_shift_m:g} m is "
            f"larger than the largest image's ground extent ({extent:.0f} m): a bias that "
            "large leaves the image's ground out of the image. Give the vendor's absolute "
            "error (tens of metres for most sensors).")
    # Nodes closer than half a correlation patch would share most of their
    # pixels.
    patch_m = settings.patch * max([ref.gsd] + list(gsds.values()))
    X, Y, missing, allowed = _nodes(models, dem, ref, gsds, settings.points_per_image,
                                    patch_m)
    if X is None:
        b = ref.bounds_lonlat
        raise ReferenceImageError(
            f"Reference {reference} (lon {b[0]:.4f} to {b[2]:.4f}, lat {b[1]:.4f} to "
            f"{b[3]:.4f}) overlaps none of the images {', '.join(sorted(models))}: choose a "
            "reference that covers them (and check its CRS).")
    warnings = []
    if allowed is not None:
        warnings.append(f"points_per_image (POINTS_PER_IMAGE) {settings.points_per_image} puts "
                        f"the grid nodes closer than half a correlation patch ({patch_m:.0f} m), "
                        f"whose pixels they would share: about {allowed} per image are "
                        "matched, half a patch apart.")
    if missing:
        warnings.append(f"{len(missing)} image(s) lie outside the reference and get no "
                        f"reference GCP: {', '.join(sorted(missing)[:5])}.")
    lon, lat = ref.lonlat(X, Y)
    h = dem.sample(lon, lat)
    pixels = {i: ImagePixels(sources[i]) for i in models if i not in missing}
    sides = {i: _ImageSide(models[i], pixels[i], dem, ref, gsds[i], max(ref.gsd, gsds[i]))
             for i in pixels}
    mx, my = ref.metres_per_unit(float(np.nanmean(lat)))
    n = settings.patch
    found: Dict[str, List[tuple]] = {i: [] for i in sides}
    counts = {i: dict(cells=0, nodata=0, no_match=0) for i in sides}
    template_cache: Dict[tuple, Optional[np.ndarray]] = {}
    wide = [i for i, side in sides.items()
            if math.ceil(settings.max_shift_m / side.gsd_work) + 1 > settings.pyramid_cells]
    # With coarse searches first, they take the first third of the progress.
    start = 0.3 if wide else 0.0
    shifts = {}
    for j, i in enumerate(wide):
        def poll(k, j=j):
            if progress is not None and progress(start * (j + k / X.size) / len(wide)):
                raise CancelledError("Matching against the reference cancelled.")
        shifts[i] = _image_shift(cv2, sides[i], ref, template_cache, X, Y, h, mx, my, n,
                                 settings, poll)
    for k in range(X.size):
        if progress is not None and progress(start + (0.9 - start) * k / X.size):
            raise CancelledError("Matching against the reference cancelled.")
        if not np.isfinite(h[k]):
            continue
        for i, side in sides.items():
            g = side.gsd_work
            dx, dy = g / mx, g / my
            r = int(math.ceil(settings.max_shift_m / g)) + 1
            x0, y0 = X[k], Y[k]
            if shifts.get(i) is not None:
                r = max(1, settings.pyramid_cells // 4)
                x0, y0 = x0 + shifts[i][0], y0 + shifts[i][1]
            ps, pl = side.rpc.project(lon[k], lat[k], h[k])
            search = side.patch(cv2, x0, y0, dx, dy, n + r + 1)
            # A cell of the image: the node's own patch lies inside it (the
            # search area may not).
            if search is None or not search[1][r:-r, r:-r].all():
                continue
            counts[i]["cells"] += 1
            tpl = _template(cv2, ref, template_cache, k, X[k], Y[k], dx, dy, n,
                            _box_blur_sigma(g / ref.gsd))
            if tpl is None:
                counts[i]["nodata"] += 1
                continue
            hit = _match_node(cv2, side, search, tpl, x0, y0, dx, dy, n, settings)
            if hit is None:
                counts[i]["no_match"] += 1
                continue
            du, dv, sc, inverted = hit
            s, l = side.ground_to_pixel(np.array([x0 + du * dx]), np.array([y0 - dv * dy]))
            found[i].append((k, float(ps), float(pl), float(s[0]), float(l[0]), sc,
                             float(inverted)))
    if progress is not None and progress(0.9):
        raise CancelledError("Matching against the reference cancelled.")
    return _assemble(models, sides, found, counts, lon, lat, h, ref, settings, warnings)


def _first_peak(cv2, search, tpl, settings):
    """The clear peak of the gradient correlation of ``tpl`` over
    ``search`` (patch, inside mask): its offset (cells) and sign (-1: the
    contrast inverted, tried where no positive peak is clear), or None."""
    if float(np.std(tpl)) < 1e-3 or float(np.std(search[0][search[1]])) < 1e-3:
        return None
    for sign in (1.0, -1.0):
        first = _correlate(cv2, search[0], search[1], tpl, sign)
        if first is not None and first[2] >= settings.min_score and \
                first[2] - first[3] >= settings.min_margin:
            return first[0], first[1], sign
    return None


def _template(cv2, ref, cache, k, x0, y0, dx, dy, n, blur):
    """The reference's patch around node ``k`` at (x0, y0) on a grid of
    steps ``dx``, ``dy`` (CRS units), low-passed by a Gaussian of ``blur``
    reference pixels, one cell larger than used on every side; cached per
    node, grid and blur."""
    key = (k, round(dx, 12), round(blur, 6))
    if key not in cache:
        u = np.arange(-(n + 1), n + 2, dtype=float)
        U, V = np.meshgrid(u, u)
        cache[key] = ref.patch(cv2, x0 + U * dx, y0 - V * dy, blur)
    return cache[key]


def _image_shift(cv2, side, ref, cache, X, Y, h, mx, my, n, settings, poll):
    """The approximate shift of an image whose search radius exceeds
    ``settings.pyramid_cells`` cells: the median offset (x, y in CRS units)
    of the clear peaks of the search at every node (``X``, ``Y``; ``h`` NaN:
    skipped) on a grid ``f`` times coarser, or None with fewer than three.
    ``poll(k)`` is called once per node."""
    g = side.gsd_work
    r = int(math.ceil(settings.max_shift_m / g)) + 1
    f = int(math.ceil(r / settings.pyramid_cells))
    gc = g * f
    rc = int(math.ceil(settings.max_shift_m / gc)) + 1
    offsets = []
    for k in range(X.size):
        poll(k)
        if not np.isfinite(h[k]):
            continue
        search = side.patch(cv2, X[k], Y[k], gc / mx, gc / my, n + rc + 1,
                            blur=_box_blur_sigma(gc / side.gsd_image))
        tpl = _template(cv2, ref, cache, k, X[k], Y[k], gc / mx, gc / my, n,
                        _box_blur_sigma(gc / ref.gsd))
        if search is None or tpl is None:
            continue
        peak = _first_peak(cv2, search, tpl, settings)
        if peak is not None:
            offsets.append((peak[0] * gc / mx, -peak[1] * gc / my))
    if len(offsets) < 3:
        return None
    return tuple(np.median(np.array(offsets), axis=0).tolist())


def _match_node(cv2, side, search, tpl, x0, y0, dx, dy, n, settings):
    """Offset (cells: u east-ward along x, v south-ward along y) from
    (x0, y0) at which the image shows the reference's patch ``tpl`` of the
    node, its score and whether the contrast is inverted; None without a
    clear peak of either sign. ``search``: the image on the search grid
    around (x0, y0) (the node, or the node moved by the image's shift); the
    second pass correlates on a grid re-centred on its peak."""
    first = _first_peak(cv2, search, tpl, settings)
    if first is None:
        return None
    du, dv, sign = first
    near = side.patch(cv2, x0 + du * dx, y0 - dv * dy, dx, dy, n + 3)
    if near is None:
        return None
    fine = _correlate(cv2, near[0], near[1], tpl, sign)
    if fine is None or abs(fine[0]) > 1.0 or abs(fine[1]) > 1.0:
        return None
    return du + fine[0], dv + fine[1], fine[2], sign < 0


def _along_height(rpc, lon, lat, h, step=10.0):
    """How the image pixel of ground points moves per metre of height at a
    fixed lon, lat: array (n, 2), pixels per metre."""
    s0, l0 = rpc.project(lon, lat, h)
    s1, l1 = rpc.project(lon, lat, h + step)
    return np.stack([s1 - s0, l1 - l0], axis=1) / step


def _assemble(models, sides, found, counts, lon, lat, h, ref, settings, warnings):
    """The geometric check per image, then the points and measurements."""
    reports, kept = [], []
    few, poor = [], []
    for i, side in sides.items():
        rows = np.array(found[i]) if found[i] else np.zeros((0, 7))
        tol = settings.ransac_cells * side.gsd_work / side.gsd_image
        inl = None
        if len(rows) >= 3:
            k = rows[:, 0].astype(int)
            inl = _bias_inliers(rows[:, 1:3], rows[:, 3:5],
                                _along_height(side.rpc, lon[k], lat[k], h[k]), tol,
                                settings.dem_error_m)
        if inl is None:
            if counts[i]["cells"]:
                few.append(i)
            inl = np.zeros(len(rows), dtype=bool)
        c = counts[i]
        reports.append(ImageReport(i, c["cells"], c["nodata"], c["no_match"], len(rows),
                                   int(inl.sum()), side.gsd_image, side.gsd_work, tol,
                                   int(rows[inl, 6].sum())))
        if c["cells"] - c["nodata"] > 0 and c["no_match"] > 0.5 * (c["cells"] - c["nodata"]):
            poor.append(f"{i} ({c['no_match']} of {c['cells'] - c['nodata']})")
        for row in rows[inl]:
            kept.append((int(row[0]), i, row[3], row[4], row[5]))
    if poor:
        warnings.append(
            "The reference has too little texture (or the ground changed) for most grid cells "
            f"of {len(poor)} image(s): cells without a match {', '.join(poor[:5])}.")
    if few:
        warnings.append(f"{len(few)} image(s) have fewer than 3 consistent matches and get no "
                        f"reference GCP: {', '.join(few[:5])}.")
    if not kept:
        tried = sum(r.cells - r.nodata for r in reports)
        lost = sum(r.no_match for r in reports)
        if not sum(r.cells for r in reports):
            raise MeasurementError(
                "No grid node's search area lies inside an image: the images' footprints on "
                "the DEM and the reference's cover barely meet. Check that the DEM is the "
                "area's elevation (DEM, DEM_VERTICAL) and that the reference covers the "
                "images' inside, not only their edge.")
        raise MeasurementError(
            f"No reference GCP was matched in any image ({lost} of {tried} cells without a "
            "match): check that the reference shows the images' ground with some texture, "
            "MAX_SHIFT_M (the vendor's error) and the DEM.")
    kept.sort(key=lambda t: (t[0], t[1]))
    nodes = np.unique([t[0] for t in kept])
    names = {k: f"REF{j + 1:05d}" for j, k in enumerate(nodes.tolist())}
    meas_pid = np.array([names[t[0]] for t in kept])
    meas_score = np.array([t[4] for t in kept])
    node_of = np.array([t[0] for t in kept])
    best = np.array([meas_score[node_of == k].max() for k in nodes])
    n_img = np.array([(node_of == k).sum() for k in nodes])
    sp = math.hypot(ref.gsd, settings.reference_accuracy_m)
    P = nodes.size
    return ReferenceGcps(
        point_id=np.array([names[k] for k in nodes.tolist()]), lon=lon[nodes], lat=lat[nodes],
        h=h[nodes], score=best, sigma_plane=np.full(P, sp),
        sigma_height=np.full(P, settings.dem_sigma_m), n_images=n_img,
        meas_point_id=meas_pid, meas_image_id=np.array([t[1] for t in kept]),
        sample=np.array([t[2] for t in kept]), line=np.array([t[3] for t in kept]),
        meas_score=meas_score, reports=tuple(reports), reference_gsd=ref.gsd,
        warnings=tuple(warnings))
