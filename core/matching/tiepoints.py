"""Tie points from the pixels: RPC-guided matching of overlapping images.

For every pair of images whose footprints overlap on the DEM, features are
found with OpenCV's SIFT in cells of a grid over the first image's part of
the overlap (a fixed grid of the image, so that the same feature serves all
its pairs and tracks span more than two images), predicted in the second
image through the RPCs and the DEM, and searched for there within
``max_bias_px`` of the prediction.

A cell keeps one match, so SIFT runs by need, not by area: its candidate
features come from a small core at the cell's centre, sized to hold them
on a textured image, and from cores twice as large, up to the whole cell,
only where that one holds too few (too little texture). SIFT is given the
core with a margin of ``SUPPORT_PX`` around it, so that the features near
the core's edge are found and described as in the whole image, and keeps
features in the core only. The second image is read around the prediction
at about the first image's resolution (a decimated read where it is at
least twice as fine), and each image's windows are detected once for all
the pairs it leads.

A match must pass Lowe's ratio test, be mutual, and agree with the pair's
smooth bias: an affine map between the predicted and the found positions,
fitted by RANSAC over the pair, that lets each match slide along the
direction in which a height error of the DEM moves it (the parallax of a
stereo pair). A cell keeps its most distinctive match whose patch
correlates (normalised cross-correlation of a patch around the first
image's pixel), refined to sub-pixel with a parabola through the peak.

Pixels are in the RPC convention (centre of the first pixel = (0, 0)),
which is also OpenCV's and numpy's (array element [r, c] is pixel (c, r)).
Heights are metres above the WGS84 ellipsoid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from ..data.importers import Imported, link_pairs
from ..errors import CancelledError, MeasurementError
from ..geometry.raytrace import TraceStatus, trace
from ..geometry.rpc import RpcModel

#: Candidate matches after which a pair's search narrows to its bias.
NARROW_AFTER = 12

#: The strongest features of a cell searched for in the second image; a
#: detection core that holds fewer makes way for a larger one.
FEATURES_PER_CELL = 8

#: Pixels that SIFT is given around a detection core on each side: the
#: support of the orientation and most of the descriptor of its finest
#: features (a few pixels across), so that those near the core's edge are
#: as SIFT finds them in the whole image.
SUPPORT_PX = 10

#: Pixels of a raster above which, without overviews, its stretch comes from
#: STRETCH_SAMPLES x STRETCH_SAMPLES windows of STRETCH_WINDOW pixels (about
#: the pixels of the decimated read below it).
STRETCH_FULL_PX = 4 * 1024 * 1024
STRETCH_SAMPLES = 16
STRETCH_WINDOW = 64


@dataclass(frozen=True)
class MatchSettings:
    """Settings of the matching.

    Attributes
    ----------
    max_bias_px : float
        Search radius around the RPC prediction (pixels): the vendor biases.
    points_per_pair : int
        Target number of tie points per pair, one per grid cell at most.
    min_track : int
        Images a track must have to be kept.
    window : int
        Side (pixels) of the first image's first detection core, centred
        on a cell's centre and clipped to the cell: its features are the
        cell's candidates, detected in the core with ``SUPPORT_PX`` around
        it. On textured images it holds ``FEATURES_PER_CELL`` features;
        where it holds fewer, cores twice as large follow, up to the whole
        cell (at least twice this side).
    ratio : float
        Lowe's ratio test threshold.
    ransac_px : float
        Largest distance (pixels) to the pair's affine bias for an inlier,
        across the direction in which a height error moves the match.
    dem_error_m : float
        Largest height error of the DEM (metres) the geometric check allows
        for: along that direction a match may lie off the affine bias by
        the shift of this height (the parallax of a stereo pair).
    patch : int
        Half size of the correlation patch (pixels).
    min_score : float
        Smallest normalised cross-correlation accepted.
    """

    max_bias_px: float = 50.0
    points_per_pair: int = 300
    min_track: int = 2
    window: int = 64
    ratio: float = 0.8
    ransac_px: float = 2.0
    dem_error_m: float = 30.0
    patch: int = 10
    min_score: float = 0.7


@dataclass(frozen=True)
class PairReport:
    """What matching one pair gave.

    Attributes
    ----------
    first, second : str
        Image ids; the first image's cells lead.
    cells : int
        Cells of the first image's grid whose centre falls inside the second.
    candidates : int
        SIFT matches that passed the ratio and mutual tests.
    kept : int
        Matches kept (geometric check and correlation).
    detected_px : int
        Pixels given to SIFT for this pair: the first image's windows
        detected for it (those of cells an earlier pair detected are not
        counted again) and the second image's search windows.
    wider : int
        Cells whose first detection core held fewer than
        ``FEATURES_PER_CELL`` features, so that a larger one was read.
    textureless : int
        Cells without any feature even in their largest core.
    """

    first: str
    second: str
    cells: int
    candidates: int
    kept: int
    detected_px: int = 0
    wider: int = 0
    textureless: int = 0


def _cv2():
    try:
        import cv2
    except ImportError:
        raise MeasurementError(
            "Matching needs OpenCV: install python3-opencv (Debian) or opencv-python-headless "
            "into QGIS's Python.") from None
    return cv2


class ImagePixels:
    """Windows of one band of a raster as 8-bit, read through GDAL.

    The stretch (2nd to 98th percentile of a decimated read of the whole
    image, or of ``STRETCH_SAMPLES`` x ``STRETCH_SAMPLES`` windows of
    ``STRETCH_WINDOW`` pixels, one at the centre of each part of a regular
    grid over a raster of more than
    ``STRETCH_FULL_PX`` pixels without overviews) is fixed per image, so any
    radiometry (uint16 pan, float) maps the same way in every window; the
    first band of multi-band rasters.
    """

    def __init__(self, path: str):
        from osgeo import gdal
        gdal.UseExceptions()
        self.ds = gdal.Open(path)
        self.band = self.ds.GetRasterBand(1)
        self.width, self.height = self.ds.RasterXSize, self.ds.RasterYSize
        if self.width * self.height <= STRETCH_FULL_PX or self.band.GetOverviewCount():
            scale = max(1, int(max(self.width, self.height) // 1024))
            small = self.band.ReadAsArray(buf_xsize=max(1, self.width // scale),
                                          buf_ysize=max(1, self.height // scale)).astype(float)
        else:
            # Without overviews a decimated read decodes every block of the
            # raster; windows spread over it decode a few.
            w, h = min(STRETCH_WINDOW, self.width), min(STRETCH_WINDOW, self.height)
            k = np.arange(STRETCH_SAMPLES) + 0.5
            xs = (k * self.width / STRETCH_SAMPLES - w / 2).astype(int)
            ys = (k * self.height / STRETCH_SAMPLES - h / 2).astype(int)
            small = np.concatenate([self.band.ReadAsArray(int(x), int(y), w, h).ravel()
                                    for y in ys for x in xs]).astype(float)
        nodata = self.band.GetNoDataValue()
        valid = small[np.isfinite(small)] if nodata is None else \
            small[np.isfinite(small) & (small != nodata)]
        lo, hi = (np.percentile(valid, [2.0, 98.0]) if valid.size else (0.0, 1.0))
        self.lo, self.span = float(lo), float(max(hi - lo, 1e-9))

    def window(self, x0: int, y0: int, w: int, h: int):
        """uint8 pixels of the window (clipped to the image) and its origin
        (column, row of its first pixel)."""
        u8, origin, _ = self.window_at_step(x0, y0, w, h, 1)
        return u8, origin

    def window_at_step(self, x0: int, y0: int, w: int, h: int, step: int):
        """The window (clipped to the image) read with one output pixel per
        ``step`` x ``step`` pixels (their average, from the raster's
        overviews where it has them): uint8 pixels, the origin (column, row
        of the window's first full-resolution pixel) and the scale (full
        pixels per output pixel along x and y). An image pixel (s, l) (RPC
        convention) is at output pixel ((s - x0 + 0.5) / sx - 0.5,
        (l - y0 + 0.5) / sy - 0.5)."""
        from osgeo import gdal
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        w = int(min(w, self.width - x0))
        h = int(min(h, self.height - y0))
        if w <= 0 or h <= 0:
            return None, (x0, y0), (1.0, 1.0)
        if step <= 1:
            a = self.band.ReadAsArray(x0, y0, w, h)
            bw, bh = w, h
        else:
            bw, bh = max(1, w // step), max(1, h // step)
            a = self.band.ReadAsArray(x0, y0, w, h, buf_xsize=bw, buf_ysize=bh,
                                      resample_alg=gdal.GRIORA_Average)
        u8 = np.clip((a.astype(float) - self.lo) / self.span * 255.0, 0, 255).astype(np.uint8)
        return u8, (x0, y0), (w / bw, h / bh)


def footprint(rpc: RpcModel, dem, n: int = 5):
    """Ground outline of an image on the DEM: lon, lat (degrees) of an n x n
    grid of its pixels ray-traced onto it (at the DEM's median height where
    a ray misses it)."""
    s, l = rpc.pixel_grid(n)
    t = trace(rpc, s, l, dem)
    lon, lat = t.lon.copy(), t.lat.copy()
    miss = ~t.ok
    if miss.any():
        loc = rpc.localize(s[miss], l[miss], np.full(int(miss.sum()), dem.fallback_height))
        lon[miss] = np.where(loc.converged, loc.lon, np.nan)
        lat[miss] = np.where(loc.converged, loc.lat, np.nan)
    good = np.isfinite(lon) & np.isfinite(lat)
    return lon[good], lat[good]


def overlapping_pairs(models: Dict[str, RpcModel], dem) -> List[Tuple[str, str]]:
    """Image pairs (ids in sorted order) whose footprints on the DEM overlap
    (bounding boxes)."""
    boxes = {}
    for i, m in models.items():
        lon, lat = footprint(m, dem)
        if lon.size:
            boxes[i] = (lon.min(), lat.min(), lon.max(), lat.max())
    ids = sorted(boxes)
    out = []
    for k, a in enumerate(ids):
        for b in ids[k + 1:]:
            A, B = boxes[a], boxes[b]
            if min(A[2], B[2]) > max(A[0], B[0]) and min(A[3], B[3]) > max(A[1], B[1]):
                out.append((a, b))
    return out


def parabola_peak(score, y, x):
    """Sub-pixel position of the peak of a correlation surface ``score``
    at its interior cell (y, x): the vertices of the parabolas through it
    and its neighbours along x and along y, as offsets (cells) from it."""
    def vertex(m, c, p):
        d = m - 2 * c + p
        return 0.0 if d >= 0 else 0.5 * (m - p) / d
    return (vertex(score[y, x - 1], score[y, x], score[y, x + 1]),
            vertex(score[y - 1, x], score[y, x], score[y + 1, x]))


def _refine(cv2, pa, pb, sa, la, sb, lb, J, half, radius=3, passes=2):
    """Sub-pixel position in B of the patch around the integer pixel (sa, la)
    of A, near (sb, lb). B is resampled into A's geometry through the local
    affine map ``J`` (2 x 2, B pixels per A pixel, from the RPCs and the
    DEM), so that images of other view angles and scales correlate; the
    correlation peak is refined by a parabola and mapped back through J.
    Returns (sb, lb, score) or None at the image edges."""
    a_img, a_org = pa.window(sa - half, la - half, 2 * half + 1, 2 * half + 1)
    if a_img is None or a_img.shape != (2 * half + 1, 2 * half + 1) or a_img.std() < 1.0:
        return None
    tpl = a_img.astype(np.float32)
    n = half + radius
    u, v = np.meshgrid(np.arange(-n, n + 1, dtype=float), np.arange(-n, n + 1, dtype=float))
    reach = int(np.ceil(np.abs(J).sum(axis=1).max() * n)) + 3
    score = None
    for _ in range(passes):
        b_img, b_org = pb.window(sb - reach, lb - reach, 2 * reach + 1, 2 * reach + 1)
        if b_img is None or b_img.shape != (2 * reach + 1, 2 * reach + 1):
            return None
        mx = (sb - b_org[0] + J[0, 0] * u + J[0, 1] * v).astype(np.float32)
        my = (lb - b_org[1] + J[1, 0] * u + J[1, 1] * v).astype(np.float32)
        area = cv2.remap(b_img.astype(np.float32), mx, my, cv2.INTER_LINEAR)
        score = cv2.matchTemplate(area, tpl, cv2.TM_CCOEFF_NORMED)
        y, x = np.unravel_index(int(np.argmax(score)), score.shape)
        if not (0 < y < score.shape[0] - 1 and 0 < x < score.shape[1] - 1):
            return None
        fx, fy = parabola_peak(score, y, x)
        du, dv = x - radius + fx, y - radius + fy
        sb, lb = sb + J[0, 0] * du + J[0, 1] * dv, lb + J[1, 0] * du + J[1, 1] * dv
    return sb, lb, float(score[y, x])


def _local_maps(ra, rb, dem, sa, la, step=8.0):
    """Local affine maps (n, 2, 2) from A pixels to B pixels at A pixels
    (sa, la), through the DEM: B pixels per A pixel."""
    s = np.concatenate([sa, sa + step, sa])
    l = np.concatenate([la, la, la + step])
    g = trace(ra, s, l, dem)
    bs, bl = rb.project(g.lon, g.lat, g.h)
    n = sa.size
    J = np.empty((n, 2, 2))
    J[:, 0, 0] = (bs[n:2 * n] - bs[:n]) / step
    J[:, 1, 0] = (bl[n:2 * n] - bl[:n]) / step
    J[:, 0, 1] = (bs[2 * n:] - bs[:n]) / step
    J[:, 1, 1] = (bl[2 * n:] - bl[:n]) / step
    bad = ~(g.ok[:n] & g.ok[n:2 * n] & g.ok[2 * n:]) | ~np.all(np.isfinite(J), axis=(1, 2))
    J[bad] = np.eye(2)
    return J


def _height_shift(ra, rb, sa, la, h, step=10.0):
    """How B's pixel of A's pixels (sa, la) on the ground at heights h
    (metres above the ellipsoid) moves per metre of height: array (n, 2),
    B pixels per metre (zero where A's ray cannot be followed)."""
    low, high = ra.localize(sa, la, h), ra.localize(sa, la, h + step)
    s0, l0 = rb.project(low.lon, low.lat, h)
    s1, l1 = rb.project(high.lon, high.lat, h + step)
    e = np.stack([s1 - s0, l1 - l0], axis=1) / step
    e[~(low.converged & high.converged) | ~np.all(np.isfinite(e), axis=1)] = 0.0
    return e


def _bias_inliers(pred, found, along, tol_px, reach_m, iterations=1000, seed=0):
    """The matches that follow one affine map from predicted to found B
    pixels (n, 2 each): within ``tol_px`` of it once each may slide along
    its height direction ``along`` (n, 2; B pixels per metre) by up to
    ``reach_m`` metres. RANSAC over seeded samples of three, then two least
    squares refits on the inliers. A boolean mask, or None when no sample
    gives three inliers."""
    n = len(pred)
    centre = pred.mean(axis=0)
    X = np.column_stack([pred - centre, np.ones(n)])
    ee = np.einsum("ij,ij->i", along, along)
    ee[ee == 0] = 1.0                                 # no slide where no height direction

    def offsets(M):
        """Distances (..., n; pixels) to the maps M (..., 3, 2) once each
        match has slid along its height direction, and the slides (metres)."""
        r = found - X @ M
        t = np.clip(np.einsum("...ij,ij->...i", r, along) / ee, -reach_m, reach_m)
        rest = r - t[..., None] * along
        return np.hypot(rest[..., 0], rest[..., 1]), t

    rng = np.random.default_rng(seed)
    samples = np.array([rng.choice(n, 3, replace=False) for _ in range(iterations)])
    A = X[samples]                                   # (iterations, 3, 3)
    ok = np.abs(np.linalg.det(A)) > 1e-6 * np.abs(X[:, :2]).max() ** 2
    if not ok.any():
        return None
    M = np.linalg.solve(A[ok], found[samples[ok]])    # (k, 3, 2)
    d, _ = offsets(M)                                 # (k, n)
    counts = (d <= tol_px).sum(axis=1)
    best = int(np.argmax(counts))
    if counts[best] < 3:
        return None
    model, inl = M[best], d[best] <= tol_px
    for _ in range(2):
        _, slide = offsets(model)
        model = np.linalg.lstsq(X[inl], found[inl] - slide[inl, None] * along[inl],
                                rcond=None)[0]
        dist, _ = offsets(model)
        if (dist <= tol_px).sum() < 3:
            break
        inl = dist <= tol_px
    return inl


@dataclass(frozen=True)
class _CellGround:
    """A cell's features on the DEM: lon, lat (degrees), h (metres above
    the ellipsoid) and whether each ray met it."""

    lon: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class CellFeatures:
    """The features of one cell of a leading image.

    Attributes
    ----------
    sample, line : ndarray, shape (n,)
        Pixels, RPC convention: the cell's strongest features (at most
        ``FEATURES_PER_CELL``), strongest first; empty where the cell has
        none (textureless).
    descriptors : ndarray, shape (n, 128), or None
        Their SIFT descriptors.
    ground : _CellGround or None
        Their rays on the DEM; None until traced, and where the cell has no
        feature.
    half : int
        Half the side (pixels) of the window they were detected in: their
        core with ``SUPPORT_PX`` around it.
    detected_px : int
        Pixels given to SIFT for this cell, over all the windows it tried.
    wider : bool
        Whether the first core held too few features, so that a larger
        one was read.
    """

    sample: np.ndarray
    line: np.ndarray
    descriptors: Optional[np.ndarray]
    ground: Optional["_CellGround"]
    half: int
    detected_px: int
    wider: bool


def window_sides(settings: MatchSettings, cw: float, ch: float) -> List[int]:
    """Sides (pixels) of the detection cores that a cell of cw x ch pixels
    tries in turn: ``settings.window``, then twice as large each time, up
    to the whole cell (at least twice the first core). Each is clipped to
    the cell where it is used."""
    first = int(settings.window)
    full = max(2 * first, int(math.ceil(max(cw, ch))))
    sides = [first]
    while sides[-1] < full:
        sides.append(min(2 * sides[-1], full))
    return sides


def _detect_cell(sift, pa, x, y, cw, ch, sides):
    """SIFT features of A's cell of cw x ch pixels centred on pixel (x, y):
    from the first of the cores of ``sides`` (pixels, clipped to the cell)
    that holds ``FEATURES_PER_CELL`` features, or from the last, each
    detected in its core with ``SUPPORT_PX`` around it. A
    :class:`CellFeatures` without its ground points."""
    px = 0
    for k, side in enumerate(sides):
        rx, ry = min(cw, side) / 2, min(ch, side) / 2
        half = int(math.ceil(max(rx, ry))) + SUPPORT_PX
        a_img, (ox, oy) = pa.window(x - half, y - half, 2 * half, 2 * half)
        if a_img is None:
            return CellFeatures(np.zeros(0), np.zeros(0), None, None, half, px, k > 0)
        px += a_img.size
        # Keypoints in the core only (the mask); the margin is their support.
        mask = np.zeros(a_img.shape, np.uint8)
        mask[max(0, math.floor(y - ry - oy)):max(0, math.ceil(y + ry - oy) + 1),
             max(0, math.floor(x - rx - ox)):max(0, math.ceil(x + rx - ox) + 1)] = 255
        kp, des = sift.detectAndCompute(a_img, mask)
        own = [] if des is None else \
            [i for i, p in enumerate(kp)
             if abs(p.pt[0] + ox - x) <= rx and abs(p.pt[1] + oy - y) <= ry]
        if len(own) >= FEATURES_PER_CELL:
            break
    if not own:
        return CellFeatures(np.zeros(0), np.zeros(0), None, None, half, px, k > 0)
    kp = [kp[i] for i in own]
    order = np.argsort([-p.response for p in kp])[:FEATURES_PER_CELL]
    sa = np.array([kp[i].pt[0] + ox for i in order])
    la = np.array([kp[i].pt[1] + oy for i in order])
    return CellFeatures(sa, la, des[own][order], None, half, px, k > 0)


def _leading_cells(sift, ra, pa, dem, cells, cw, ch, settings, key, cache, should_stop):
    """The :class:`CellFeatures` of A's cells (centres (n, 2), pixels)
    with their ground points, from ``cache`` where an earlier pair
    detected them (keyed by ``key(x, y)``), else detected and cached; the
    rays of the newly detected cells are traced together. Also the pixels
    detected here (the new cells only)."""
    sides = window_sides(settings, cw, ch)
    new, px = [], 0
    for x, y in cells:
        if should_stop is not None and should_stop():
            raise CancelledError("Matching cancelled.")
        if key(x, y) in cache:
            continue
        c = _detect_cell(sift, pa, x, y, cw, ch, sides)
        px += c.detected_px
        new.append((key(x, y), c))
    with_features = [c for _, c in new if c.sample.size]
    if with_features:
        g = trace(ra, np.concatenate([c.sample for c in with_features]),
                  np.concatenate([c.line for c in with_features]), dem)
        ends = np.cumsum([c.sample.size for c in with_features])[:-1]
        parts = iter(zip(*(np.split(getattr(g, f), ends) for f in ("lon", "lat", "h", "status"))))
    for k, c in new:
        if c.sample.size:
            lon, lat, h, status = next(parts)
            c = replace(c, ground=_CellGround(lon, lat, h, status == TraceStatus.OK))
        cache[k] = c
    return [cache[key(x, y)] for x, y in cells], px


def match_pair(a_id, b_id, models, pixels, dem, settings: MatchSettings = MatchSettings(),
               should_stop: Optional[Callable[[], bool]] = None,
               cache: Optional[dict] = None):
    """Matches of one image pair: array (n, 5) of sa, la, sb, lb, score
    (pixels, RPC convention) and a :class:`PairReport`.

    ``cache`` (a dict kept over the pairs of a block) holds the features of
    A's cells: the grid of an image is the same in all the pairs it leads,
    so its cells are detected once."""
    cv2 = _cv2()
    cache = {} if cache is None else cache
    ra, rb = models[a_id], models[b_id]
    pa, pb = pixels[a_id], pixels[b_id]
    sift = cv2.SIFT_create()
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    # The fixed cell grid of A: about points_per_pair cells over the image;
    # only the cells whose centre falls inside B are matched.
    n = max(1, int(round(math.sqrt(settings.points_per_pair))))
    cw, ch = pa.width / n, pa.height / n
    cx = (np.arange(n) + 0.5) * cw
    cy = (np.arange(n) + 0.5) * ch
    CX, CY = np.meshgrid(cx, cy)
    centres = trace(ra, CX.ravel(), CY.ravel(), dem)
    ok = centres.ok
    ps, pl = rb.project(centres.lon[ok], centres.lat[ok], centres.h[ok])
    inside = (ps >= 0) & (ps < pb.width) & (pl >= 0) & (pl < pb.height)
    cells = np.stack([CX.ravel()[ok][inside], CY.ravel()[ok][inside]], axis=1)
    cell_pred = np.stack([ps[inside], pl[inside]], axis=1)
    cell_maps = _local_maps(ra, rb, dem, cells[:, 0], cells[:, 1]) if len(cells) else []
    feats, detected = _leading_cells(sift, ra, pa, dem, cells, cw, ch, settings,
                                     lambda x, y: (a_id, n, float(x), float(y)), cache,
                                     should_stop)
    # A's features predicted in B, all cells at once.
    traced = [f for f in feats if f.ground is not None]
    if traced:
        qs_all, ql_all = rb.project(np.concatenate([f.ground.lon for f in traced]),
                                    np.concatenate([f.ground.lat for f in traced]),
                                    np.concatenate([f.ground.h for f in traced]))
        ends = np.cumsum([f.sample.size for f in traced])[:-1]
        predicted = iter(zip(np.split(qs_all, ends), np.split(ql_all, ends)))
    cand = []
    offsets = []
    for k, f in enumerate(feats):
        if should_stop is not None and should_stop():
            raise CancelledError("Matching cancelled.")
        if f.ground is None:
            continue
        qs, ql = next(predicted)
        g = f.ground
        if not g.ok.any():
            continue
        sa, la, desa = f.sample, f.line, f.descriptors
        qs = np.where(g.ok, qs, np.nan)
        ql = np.where(g.ok, ql, np.nan)
        # B around the prediction, resampled into A's geometry through the
        # local affine map of the RPCs and the DEM: images of other view
        # angles and scales then look alike to SIFT.
        # Once the pair's bias shows in the first matches, the search narrows
        # to it (their median offset, four robust spreads and 3 px around).
        J = cell_maps[k]
        Jinv = np.array([[J[1, 1], -J[0, 1]], [-J[1, 0], J[0, 0]]]) / (
            J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0])
        shift, radius = np.zeros(2), settings.max_bias_px
        if len(offsets) >= NARROW_AFTER:
            off = np.array(offsets)
            shift = np.median(off, axis=0)
            mad = float(np.median(np.hypot(*(off - shift).T)))
            radius = min(settings.max_bias_px, 4.0 * 1.4826 * mad + 3.0)
        centre = cell_pred[k] + shift
        bias_a = radius * float(np.abs(Jinv).sum(axis=1).max())
        reach = int(f.half + bias_a + 4)
        u, v = np.meshgrid(np.arange(-reach, reach + 1, dtype=float),
                           np.arange(-reach, reach + 1, dtype=float))
        bx = centre[0] + J[0, 0] * u + J[0, 1] * v
        by = centre[1] + J[1, 0] * u + J[1, 1] * v
        x0, y0 = int(np.floor(bx.min())) - 1, int(np.floor(by.min())) - 1
        # Where B is at least twice as fine as A, its window is read at about
        # A's resolution: the remap would otherwise skip B's pixels (aliasing)
        # after reading them all.
        step = int(math.sqrt(abs(float(np.linalg.det(J)))))
        b_raw, b_org, (sx, sy) = pb.window_at_step(x0, y0, int(np.ceil(bx.max())) - x0 + 3,
                                                   int(np.ceil(by.max())) - y0 + 3, step)
        if b_raw is None:
            continue
        b_img = cv2.remap(b_raw, ((bx - b_org[0] + 0.5) / sx - 0.5).astype(np.float32),
                          ((by - b_org[1] + 0.5) / sy - 0.5).astype(np.float32),
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        detected += b_img.size
        # B's keypoints where A's core can be found (its support around).
        b_mask = np.zeros(b_img.shape, np.uint8)
        b_mask[SUPPORT_PX:-SUPPORT_PX, SUPPORT_PX:-SUPPORT_PX] = 255
        kpb, desb = sift.detectAndCompute(b_img, b_mask)
        if desb is None or len(kpb) < 2:
            continue
        fwd = matcher.knnMatch(desa, desb, k=2)
        back = {m[0].queryIdx: m[0].trainIdx for m in matcher.knnMatch(desb, desa, k=1) if m}
        for m in fwd:
            if len(m) < 2 or m[0].distance > settings.ratio * m[1].distance:
                continue
            i, j = m[0].queryIdx, m[0].trainIdx
            if back.get(j) != i or not g.ok[i]:
                continue
            du, dv = kpb[j].pt[0] - reach, kpb[j].pt[1] - reach
            fb = (centre[0] + J[0, 0] * du + J[0, 1] * dv,
                  centre[1] + J[1, 0] * du + J[1, 1] * dv)
            if math.hypot(fb[0] - qs[i], fb[1] - ql[i]) > settings.max_bias_px or \
                    math.hypot(fb[0] - qs[i] - shift[0], fb[1] - ql[i] - shift[1]) > radius:
                continue
            offsets.append((fb[0] - qs[i], fb[1] - ql[i]))
            cand.append((k, sa[i], la[i], fb[0], fb[1], qs[i], ql[i],
                         m[1].distance - m[0].distance, g.h[i]))
    report = dict(first=a_id, second=b_id, cells=len(cells), candidates=len(cand),
                  detected_px=int(detected), wider=sum(f.wider for f in feats),
                  textureless=sum(f.sample.size == 0 for f in feats))
    if len(cand) < 3:
        return np.zeros((0, 5)), PairReport(**report, kept=0)
    c = np.array(cand)
    # The pair's bias is smooth: the found positions follow the predicted
    # ones by one affine map, up to the parallax of the DEM's height error;
    # RANSAC throws out what does not.
    inl = _bias_inliers(c[:, 5:7], c[:, 3:5], _height_shift(ra, rb, c[:, 1], c[:, 2], c[:, 8]),
                        settings.ransac_px, settings.dem_error_m)
    if inl is None:
        return np.zeros((0, 5)), PairReport(**report, kept=0)
    c = c[inl]
    # One match per cell: the most distinctive of those whose patch
    # correlates (one correlation pass each), so that a cell whose most
    # distinctive match fails the correlation keeps its next one.
    half = settings.patch
    sa_all = np.round(c[:, 1])
    la_all = np.round(c[:, 2])
    maps = _local_maps(ra, rb, dem, sa_all, la_all)
    # The patch is centred on A's integer pixel; B's estimate moves with it.
    sb_all = c[:, 3] + maps[:, 0, 0] * (sa_all - c[:, 1]) + maps[:, 0, 1] * (la_all - c[:, 2])
    lb_all = c[:, 4] + maps[:, 1, 0] * (sa_all - c[:, 1]) + maps[:, 1, 1] * (la_all - c[:, 2])
    best = {}
    for j in np.argsort(-c[:, 7], kind="stable"):
        k = int(c[j, 0])
        if k in best:
            continue
        r = _refine(cv2, pa, pb, int(sa_all[j]), int(la_all[j]), sb_all[j], lb_all[j], maps[j],
                    half, passes=1)
        if r is not None and r[2] >= settings.min_score:
            best[k] = j
    out = []
    for k in sorted(best):
        j = best[k]
        r = _refine(cv2, pa, pb, int(sa_all[j]), int(la_all[j]), sb_all[j], lb_all[j], maps[j],
                    half)
        if r is None or r[2] < settings.min_score:
            continue
        out.append((sa_all[j], la_all[j], r[0], r[1], r[2]))
    arr = np.array(out) if out else np.zeros((0, 5))
    return arr, PairReport(**report, kept=len(out))


def _inside_domain(models, a, b, matches):
    """(a, b, matches) with the matches whose pixel lies outside either
    image's RPC domain left out: the intake's test
    (:meth:`RpcModel.pixels_outside_domain`), so that the adjustment takes
    every match this gives. ``matches``: rows (sample_a, line_a, sample_b,
    line_b), pixels in the RPC convention."""
    out = models[a].pixels_outside_domain(matches[:, 0], matches[:, 1]) | \
        models[b].pixels_outside_domain(matches[:, 2], matches[:, 3])
    return a, b, matches[~out]


def match_block(models: Dict[str, RpcModel], sources: Dict[str, str], dem,
                settings: MatchSettings = MatchSettings(),
                progress: Optional[Callable[[float], bool]] = None):
    """Tie points of a block: every overlapping pair matched and the matches
    linked into tracks (:func:`importers.link_pairs`: the first image's
    pixels are integers on a fixed grid, so a feature matched in several
    pairs joins them). Returns (Imported, scores per measurement, list of
    PairReport). ``sources``: image id -> raster path with pixels."""
    pixels = {i: ImagePixels(sources[i]) for i in models}
    pairs = overlapping_pairs(models, dem)
    if not pairs:
        raise MeasurementError("No two images overlap on the DEM: nothing to match.")
    found, reports, scores = [], [], {}
    cells = {}
    for k, (a, b) in enumerate(pairs):
        stop = None if progress is None else (lambda f=k / len(pairs): bool(progress(f)))
        ma = models[a]
        centre = _local_maps(ma, models[b], dem, np.array([(ma.width or 2) / 2.0]),
                             np.array([(ma.height or 2) / 2.0]))[0]
        if abs(np.linalg.det(centre)) < 0.8:
            # The coarser image leads: the finer one, resampled into its
            # geometry, loses detail it does not have (the other way round
            # SIFT finds features of the fine image that the coarse lacks).
            a, b = b, a
        m, rep = match_pair(a, b, models, pixels, dem, settings, stop, cells)
        reports.append(rep)
        if len(m):
            found.append((a, b, m[:, :4]))
            for row in m:
                scores[(b, round(row[2], 6), round(row[3], 6))] = row[4]
        if progress is not None and progress((k + 1) / len(pairs)):
            raise CancelledError("Matching cancelled.")
    if not found:
        raise MeasurementError("No tie point was found in any overlapping pair: check the DEM, "
                               "MAX_BIAS_PX and that the images hold pixels.")
    found = [_inside_domain(models, a, b, m) for a, b, m in found]
    imp = link_pairs(found, prefix="T")
    counts = {}
    for p in imp.point_id.tolist():
        counts[p] = counts.get(p, 0) + 1
    keep = np.array([counts[p] >= settings.min_track for p in imp.point_id.tolist()])
    score = np.array([scores.get((i, round(s, 6), round(l, 6)), 1.0)
                      for i, s, l in zip(imp.image_id.tolist(), imp.sample.tolist(),
                                         imp.line.tolist())])
    kept = Imported(imp.point_id[keep], imp.image_id[keep], imp.sample[keep], imp.line[keep],
                    notes=imp.notes, track_lengths=np.bincount(
                        np.unique(imp.point_id[keep], return_counts=True)[1]))
    return kept, score[keep], reports
