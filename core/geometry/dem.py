"""Digital elevation models: sampling in the DEM's own CRS and vertical datums.

Every height leaving this module is in metres above the WGS84 ellipsoid, the
reference of RPC heights. A DEM referenced to a geoid (EGM96, EGM2008: SRTM,
ASTER GDEM, Copernicus DEM) is converted on loading through PROJ; when PROJ's
geoid grid is missing the load fails instead of applying a silent zero shift.

Queries are in ``lon, lat`` (degrees, WGS84); they are transformed into the
DEM's horizontal CRS with pyproj, so DEMs in projected CRSs work too.
"""

from __future__ import annotations

import enum
import os
import warnings
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..errors import DemError
from .geodesy import metres_per_degree, transform_arrays

#: Smallest sigma (metres) of the fallback height of points outside the
#: DEM's cover: a height nobody measured, only kept from drifting.
FALLBACK_SIGMA = 50.0


class VerticalReference(enum.Enum):
    """Vertical reference of the heights stored in a DEM file."""

    ELLIPSOID = 0
    EGM96 = 1
    EGM2008 = 2
    #: The file's own vertical CRS (:func:`detect_vertical`).
    AUTO = 3


#: Vertical CRS codes of the geoids (EPSG).
GEOID_EPSG = {VerticalReference.EGM96: 5773, VerticalReference.EGM2008: 3855}


def geoid_undulation(lon, lat, reference: VerticalReference) -> np.ndarray:
    """Geoid undulation N (metres) at ``lon, lat`` (degrees), so that
    ellipsoidal height = geoid height + N.

    Raises
    ------
    DemError
        When PROJ does not have the grid of the geoid (it would otherwise
        silently return a zero shift).
    """
    lon = np.asarray(lon, dtype=float)
    lat = np.asarray(lat, dtype=float)
    if reference is VerticalReference.ELLIPSOID:
        return np.zeros(np.broadcast(lon, lat).shape)
    from pyproj import network
    from pyproj import transformer as _tr

    if os.environ.get("PROJ_NETWORK", "").upper() == "ON":
        network.set_network_enabled(True)
    code = GEOID_EPSG[reference]
    with warnings.catch_warnings():
        # pyproj warns about the missing grid; we raise instead.
        warnings.simplefilter("ignore", UserWarning)
        group = _tr.TransformerGroup(f"EPSG:4326+{code}", "EPSG:4979", always_xy=True)
    if not group.best_available or not group.transformers:
        missing = ", ".join(
            op.grids[0].short_name for op in group.unavailable_operations if op.grids) or "unknown"
        name = missing.split(",")[0] if missing != "unknown" else "NAME"
        raise DemError(
            f"The {reference.name} geoid grid is not available to PROJ (missing: {missing}). "
            f"Get it with `projsync --file {name}` (into ~/.local/share/proj), copy the file "
            "into PROJ's data directory (PROJ_DATA), or let PROJ fetch grids from its network: "
            "set PROJ_NETWORK=ON, or in QGIS enable Settings > Options > Network so that PROJ "
            "may download. Or choose another vertical reference. rpcblock never applies a "
            "silent zero shift.")
    t = group.transformers[0]
    _, _, z = transform_arrays(t, lon, lat, 0.0)
    if z.size and np.all(z == 0.0):
        raise DemError(f"PROJ returned a zero {reference.name} geoid undulation everywhere; "
                       "its geoid grid is probably missing.")
    return z


@dataclass(eq=False)
class Dem:
    """A DEM held in memory, heights in metres above the WGS84 ellipsoid.

    Attributes
    ----------
    heights : ndarray, shape (rows, cols)
        Ellipsoidal heights (metres) at the cell centres; NaN at nodata.
    geotransform : tuple of 6 floats
        GDAL geotransform (corner of the first cell), north-up.
    crs_wkt : str
        Horizontal CRS of the grid.
    path : str
        Source file, for messages.
    vertical : VerticalReference
        Reference of the heights in the file (already converted here).
    interpolation : str
        ``"bilinear"`` (default) or ``"nearest"``.
    """

    heights: np.ndarray
    geotransform: Tuple[float, ...]
    crs_wkt: str
    path: str = ""
    vertical: VerticalReference = VerticalReference.ELLIPSOID
    interpolation: str = "bilinear"

    def __post_init__(self):
        gt = self.geotransform
        if gt[2] != 0 or gt[4] != 0:
            raise DemError(f"DEM {self.path}: rotated geotransforms are not supported.")
        if self.interpolation not in ("bilinear", "nearest"):
            raise DemError(f"DEM interpolation {self.interpolation!r} unknown "
                           "(bilinear or nearest).")
        from pyproj import CRS, Transformer

        crs = CRS.from_wkt(self.crs_wkt) if self.crs_wkt else CRS.from_epsg(4326)
        horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
        self._geographic = horizontal.is_geographic and horizontal.equals(CRS.from_epsg(4326),
                                                                          ignore_axis_order=True)
        self._to_dem = None if self._geographic else Transformer.from_crs(
            "EPSG:4326", horizontal, always_xy=True)
        self._to_lonlat = None if self._geographic else Transformer.from_crs(
            horizontal, "EPSG:4326", always_xy=True)
        valid = self.heights[np.isfinite(self.heights)]
        if valid.size == 0:
            raise DemError(f"DEM {self.path} holds no valid height (all nodata).")
        self.h_min = float(valid.min())
        self.h_max = float(valid.max())
        #: Height (metres above the ellipsoid) and sigma (metres) a point
        #: gets where the DEM has no value (outside its cover): the median of
        #: the DEM and the spread of its heights, at least FALLBACK_SIGMA.
        self.fallback_height = float(np.median(valid))
        self.fallback_sigma = max(float(np.std(valid)), FALLBACK_SIGMA)
        if not hasattr(self, "filled_cells"):
            #: Nodata cells filled by interpolation on loading.
            self.filled_cells = 0
            #: How the vertical reference was found ("auto"), else "".
            self.vertical_note = ""
            #: Plausibility warnings of the file's heights.
            self.notes = []
            #: Heights outside PLAUSIBLE_HEIGHTS that no image sees, left
            #: out (information), else "".
            self.range_note = ""
        rows, cols = self.heights.shape
        xs = gt[0] + np.array([0, cols, cols, 0]) * gt[1]
        ys = gt[3] + np.array([0, 0, rows, rows]) * gt[5]
        lon, lat = self.to_lonlat(xs, ys)
        #: Bounding box of the DEM, (lon_min, lat_min, lon_max, lat_max), degrees.
        self.bounds_lonlat = (float(np.min(lon)), float(np.min(lat)),
                              float(np.max(lon)), float(np.max(lat)))

    # ---------------------------------------------------------------- loading
    @classmethod
    def open(cls, path: str, vertical: VerticalReference = VerticalReference.ELLIPSOID,
             band: int = 1, interpolation: str = "bilinear", footprints=None,
             unit: float = 1.0) -> "Dem":
        """Read a DEM raster with GDAL and convert its heights to ellipsoidal.

        ``unit``: metres per unit of the file's heights (0.3048 for a DEM in
        feet); the heights are converted to metres first.

        ``footprints`` (image_id -> RpcModel, optional): the images the DEM
        serves. Heights outside ``PLAUSIBLE_HEIGHTS`` are then an error only
        under the images' footprints (:func:`cells_under`); elsewhere (the
        sea floor of a topo-bathymetric DEM that no image sees) they are left
        out as nodata and ``range_note`` says so. Without ``footprints`` any
        such height in the file is an error.

        Raises
        ------
        DemError
            When the file cannot be read, has no CRS, holds implausible
            heights where it is used, or the geoid grid needed by
            ``vertical`` is missing.
        """
        from osgeo import gdal

        gdal.UseExceptions()
        source = path.split("|")[0]
        if not os.path.exists(source) and not source.startswith("/vsi"):
            raise DemError(f"DEM file {source} does not exist.")
        try:
            ds = gdal.Open(source)
        except RuntimeError as exc:
            raise DemError(f"GDAL cannot open the DEM {source}: {exc}") from None
        if ds is None:
            raise DemError(f"GDAL cannot open the DEM {source}.")
        wkt = ds.GetProjection()
        if not wkt:
            raise DemError(f"DEM {source} has no coordinate reference system.")
        b = ds.GetRasterBand(band)
        heights = b.ReadAsArray().astype(np.float64)
        nodata = b.GetNoDataValue()
        if nodata is not None:
            heights[heights == nodata] = np.nan
        heights[~np.isfinite(heights)] = np.nan
        notes = plausible_heights(heights, source, nodata is not None)
        if unit != 1.0:
            heights *= unit
        implausible = implausible_cells(heights)
        if implausible.any() and footprints is None:
            raise DemError(_implausible_message(heights, implausible, source, ""))
        note = ""
        if vertical is VerticalReference.AUTO:
            vertical, note = detect_vertical(ds)
        filled = _fill_holes(heights)
        dem = cls(heights=heights, geotransform=tuple(ds.GetGeoTransform()), crs_wkt=wkt,
                  path=source, vertical=VerticalReference.ELLIPSOID, interpolation=interpolation)
        dem.filled_cells = filled
        dem.vertical_note = note
        dem.notes = notes
        if implausible.any():
            dem._leave_out_implausible(implausible, footprints)
        if vertical is not VerticalReference.ELLIPSOID:
            dem.heights = dem.heights + dem._undulation_grid(vertical)
            dem.vertical = vertical
            dem.__post_init__()
        return dem

    def _leave_out_implausible(self, implausible, footprints):
        """Refuse the implausible cells (bool grid) under the ``footprints``'
        images, make the others nodata and say so in ``range_note``."""
        under = cells_under(self, footprints)
        seen = implausible & under
        if seen.any():
            raise DemError(_implausible_message(self.heights, seen, self.path,
                                                " under the images' footprints"))
        bad = self.heights[implausible]
        lo, hi = PLAUSIBLE_HEIGHTS
        self.range_note = (
            f"DEM {self.path}: {int(implausible.sum())} cells hold heights from {bad.min():g} "
            f"to {bad.max():g} m, outside {lo:g} to {hi:g} m, but no image sees them (outside "
            "every image's footprint, e.g. the sea floor of a topo-bathymetric DEM): left out "
            "as nodata.")
        self.heights[implausible] = np.nan
        self.__post_init__()

    def _undulation_grid(self, vertical: VerticalReference) -> np.ndarray:
        """Geoid undulation (metres) at every cell centre."""
        rows, cols = self.heights.shape
        gt = self.geotransform
        x = gt[0] + (np.arange(cols) + 0.5) * gt[1]
        y = gt[3] + (np.arange(rows) + 0.5) * gt[5]
        X, Y = np.meshgrid(x, y)
        lon, lat = self.to_lonlat(X.ravel(), Y.ravel())
        return geoid_undulation(lon, lat, vertical).reshape(rows, cols)

    # ------------------------------------------------------------- transforms
    def to_lonlat(self, x, y):
        """DEM CRS coordinates to lon, lat (degrees)."""
        if self._to_lonlat is None:
            return np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return transform_arrays(self._to_lonlat, x, y)

    def to_dem_xy(self, lon, lat):
        """lon, lat (degrees) to DEM CRS coordinates."""
        if self._to_dem is None:
            return np.asarray(lon, dtype=float), np.asarray(lat, dtype=float)
        return transform_arrays(self._to_dem, lon, lat)

    @property
    def cell_size_degrees(self) -> float:
        """Approximate cell size in degrees of latitude (for step sizes)."""
        gt = self.geotransform
        if self._geographic:
            return float(min(abs(gt[1]), abs(gt[5])))
        return float(min(abs(gt[1]), abs(gt[5]))) / 111_000.0

    # --------------------------------------------------------------- sampling
    def sample(self, lon, lat) -> np.ndarray:
        """Ellipsoidal height (metres) at ``lon, lat`` (degrees).

        Bilinear between cell centres (or nearest cell). NaN outside the DEM
        and wherever an interpolation neighbour is nodata: a height is never
        made up.
        """
        lon = np.asarray(lon, dtype=float)
        shape = lon.shape
        x, y = self.to_dem_xy(lon.ravel(), np.asarray(lat, dtype=float).ravel())
        gt = self.geotransform
        rows, cols = self.heights.shape
        col = (x - gt[0]) / gt[1]
        row = (y - gt[3]) / gt[5]
        inside = (col >= 0) & (col <= cols) & (row >= 0) & (row <= rows)
        # NaN coordinates (points without a position) are simply outside.
        col = np.where(inside, col, 0.0)
        row = np.where(inside, row, 0.0)
        out = np.full(col.shape, np.nan)
        if self.interpolation == "nearest":
            c = np.clip(np.floor(col).astype(np.int64), 0, cols - 1)
            r = np.clip(np.floor(row).astype(np.int64), 0, rows - 1)
            out[inside] = self.heights[r[inside], c[inside]]
            return out.reshape(shape)
        # Bilinear between cell centres; in the outer half cell the value is
        # held constant (clamped weights) instead of extrapolated.
        cc = np.clip(col - 0.5, 0.0, cols - 1.0)
        rr = np.clip(row - 0.5, 0.0, rows - 1.0)
        c0 = np.minimum(np.floor(cc).astype(np.int64), max(cols - 2, 0))
        r0 = np.minimum(np.floor(rr).astype(np.int64), max(rows - 2, 0))
        c1 = np.minimum(c0 + 1, cols - 1)
        r1 = np.minimum(r0 + 1, rows - 1)
        fx = cc - c0
        fy = rr - r0
        H = self.heights
        v = np.zeros(col.shape)
        for w, r, c in (((1 - fx) * (1 - fy), r0, c0), (fx * (1 - fy), r0, c1),
                        ((1 - fx) * fy, r1, c0), (fx * fy, r1, c1)):
            # A neighbour of zero weight does not count, even when it is nodata.
            v += np.where(w > 0, w * H[r, c], 0.0)
        out[inside] = v[inside]
        return out.reshape(shape)

    def sample_with_gradient(self, lon, lat, step_deg: Optional[float] = None):
        """Height (metres) and its slope by lon and lat (metres per degree).

        Geographic DEMs with bilinear interpolation: the exact slope of the
        bilinear surface of the cell. Otherwise a central difference over
        ``step_deg`` (default a fifth of a cell), valid in any DEM CRS.
        """
        lon = np.asarray(lon, dtype=float)
        lat = np.asarray(lat, dtype=float)
        if self._geographic and self.interpolation == "bilinear" and step_deg is None:
            return self._bilinear_with_gradient(lon, lat)
        d = step_deg or self.cell_size_degrees / 5.0
        h = self.sample(lon, lat)
        dlon = (self.sample(lon + d, lat) - self.sample(lon - d, lat)) / (2 * d)
        dlat = (self.sample(lon, lat + d) - self.sample(lon, lat - d)) / (2 * d)
        return h, dlon, dlat

    def _bilinear_with_gradient(self, lon, lat):
        gt = self.geotransform
        rows, cols = self.heights.shape
        shape = lon.shape
        col = (lon.ravel() - gt[0]) / gt[1]
        row = (lat.ravel() - gt[3]) / gt[5]
        inside = (col >= 0) & (col <= cols) & (row >= 0) & (row <= rows)
        col = np.where(inside, col, 0.5)
        row = np.where(inside, row, 0.5)
        cc = np.clip(col - 0.5, 0.0, cols - 1.0)
        rr = np.clip(row - 0.5, 0.0, rows - 1.0)
        c0 = np.minimum(cc.astype(np.int64), max(cols - 2, 0))
        r0 = np.minimum(rr.astype(np.int64), max(rows - 2, 0))
        c1 = np.minimum(c0 + 1, cols - 1)
        r1 = np.minimum(r0 + 1, rows - 1)
        fx = cc - c0
        fy = rr - r0
        H = self.heights
        h00, h01, h10, h11 = H[r0, c0], H[r0, c1], H[r1, c0], H[r1, c1]
        # Zero-weight neighbours do not count, even when they are nodata.
        h01 = np.where(fx > 0, h01, np.where(np.isnan(h01), h00, h01))
        h10 = np.where(fy > 0, h10, np.where(np.isnan(h10), h00, h10))
        h11 = np.where((fx > 0) & (fy > 0), h11,
                       np.where(np.isnan(h11), np.where(fx > 0, h01, h10), h11))
        top = h00 + fx * (h01 - h00)
        bottom = h10 + fx * (h11 - h10)
        h = top + fy * (bottom - top)
        # Inside the outer half cell the surface is held flat (clamped weights).
        flat_x = (col - 0.5 < 0) | (col - 0.5 > cols - 1)
        flat_y = (row - 0.5 < 0) | (row - 0.5 > rows - 1)
        dhdx = np.where(flat_x, 0.0, (1 - fy) * (h01 - h00) + fy * (h11 - h10))
        dhdy = np.where(flat_y, 0.0, (bottom - top))
        h = np.where(inside, h, np.nan)
        return (h.reshape(shape), (dhdx / gt[1]).reshape(shape), (dhdy / gt[5]).reshape(shape))


class CorrectedDem:
    """A DEM plus a planar correction c0 + c1 * east_km + c2 * north_km about
    (lon0, lat0): the block's DEM offset and tilt estimated from GCP heights.
    Offers the sampling interface of :class:`Dem` (metres above the ellipsoid)."""

    def __init__(self, dem, lon0, lat0, coeffs):
        self.dem = dem
        self.lon0, self.lat0 = float(lon0), float(lat0)
        self.coeffs = np.zeros(3)
        self.coeffs[:len(coeffs)] = coeffs
        mx, my = metres_per_degree(self.lat0)
        self._kx, self._ky = float(mx) / 1000.0, float(my) / 1000.0

    def correction(self, lon, lat):
        e = (np.asarray(lon, float) - self.lon0) * self._kx
        n = (np.asarray(lat, float) - self.lat0) * self._ky
        return self.coeffs[0] + self.coeffs[1] * e + self.coeffs[2] * n

    def sample(self, lon, lat):
        return self.dem.sample(lon, lat) + self.correction(lon, lat)

    def sample_with_gradient(self, lon, lat, step_deg=None):
        h, gx, gy = self.dem.sample_with_gradient(lon, lat, step_deg)
        return (h + self.correction(lon, lat), gx + self.coeffs[1] * self._kx,
                gy + self.coeffs[2] * self._ky)

    def __getattr__(self, name):
        return getattr(self.dem, name)


#: Heights a DEM of the Earth can hold (metres): the Dead Sea shore is at
#: -430 m, Everest at 8,849 m.
PLAUSIBLE_HEIGHTS = (-500.0, 9000.0)
#: Values that producers write into voids.
VOID_VALUES = (-32768.0, -32767.0, -9999.0, -99999.0, -3.4028234663852886e38)


def implausible_cells(heights: np.ndarray) -> np.ndarray:
    """Cells of a DEM grid (metres) whose heights lie outside
    ``PLAUSIBLE_HEIGHTS``, bool of the grid's shape (nodata is not)."""
    lo, hi = PLAUSIBLE_HEIGHTS
    with np.errstate(invalid="ignore"):
        return (heights < lo) | (heights > hi)


def _implausible_message(heights, mask, path, where):
    lo, hi = PLAUSIBLE_HEIGHTS
    bad = heights[mask]
    return (f"DEM {path}: {int(mask.sum())} cells{where} hold heights from {bad.min():g} to "
            f"{bad.max():g}, outside {lo:g} to {hi:g} m. Is it in metres (not feet or scaled "
            "integers), and its voids flagged as nodata?")


def cells_under(dem: "Dem", footprints, n: int = 5) -> np.ndarray:
    """The cells of ``dem``'s grid the images of ``footprints`` (image_id ->
    RpcModel) can see, bool of the grid's shape: cell centres inside the
    convex hull of an image's border pixels localised at the lowest and the
    highest plausible height of the DEM (metres above the ellipsoid), grown
    by one cell (the bilinear neighbours)."""
    from scipy import ndimage
    from scipy.spatial import Delaunay, QhullError

    rows, cols = dem.heights.shape
    under = np.zeros((rows, cols), dtype=bool)
    lo, hi = PLAUSIBLE_HEIGHTS
    valid = dem.heights[np.isfinite(dem.heights)]
    ok = valid[(valid >= lo) & (valid <= hi)]
    heights = (float(ok.min()), float(ok.max())) if ok.size else (0.0, 0.0)
    gt = dem.geotransform
    for rpc in (footprints or {}).values():
        lon, lat = rpc.outline(heights, n)
        if lon.size < 3:
            continue
        x, y = dem.to_dem_xy(lon, lat)
        c = (x - gt[0]) / gt[1]
        r = (y - gt[3]) / gt[5]
        c0, c1 = max(int(np.floor(c.min())) - 1, 0), min(int(np.ceil(c.max())) + 1, cols)
        r0, r1 = max(int(np.floor(r.min())) - 1, 0), min(int(np.ceil(r.max())) + 1, rows)
        if c0 >= c1 or r0 >= r1:
            continue
        C, R = np.meshgrid(np.arange(c0, c1) + 0.5, np.arange(r0, r1) + 0.5)
        try:
            hull = Delaunay(np.stack([c, r], axis=1))
        except (QhullError, ValueError):    # a degenerate outline (a line) has no area
            continue
        inside = hull.find_simplex(np.stack([C.ravel(), R.ravel()], axis=1)) >= 0
        under[r0:r1, c0:c1] |= inside.reshape(C.shape)
    return ndimage.binary_dilation(under, iterations=1) if under.any() else under


def plausible_heights(heights: np.ndarray, path: str, has_nodata: bool) -> list:
    """Check a DEM grid's heights (metres) in place and return warnings.

    Void values (``VOID_VALUES``) in a file without a nodata flag are masked
    (a warning with the count); a grid that is 0 m everywhere, or in large
    part, gets a warning. Heights outside ``PLAUSIBLE_HEIGHTS`` are judged
    where the block is (:meth:`Dem.open`).
    """
    notes = []
    if not has_nodata:
        void = np.isin(heights, VOID_VALUES)
        if void.any():
            values = ", ".join(f"{v:g}" for v in np.unique(heights[void]))
            heights[void] = np.nan
            notes.append(f"DEM {path} declares no nodata value, but {int(void.sum())} cells hold "
                         f"{values}, a void value: they are taken as nodata.")
    valid = heights[np.isfinite(heights)]
    if not valid.size:
        return notes
    zero = np.count_nonzero(valid == 0.0)
    if zero == valid.size:
        notes.append(f"DEM {path} is 0 m everywhere: a placeholder, not terrain; heights come "
                     "from it alone on weak blocks.")
    elif zero > 0.2 * valid.size:
        notes.append(f"{100.0 * zero / valid.size:.0f} % of DEM {path} is exactly 0 m: sea, or "
                     "voids without a nodata flag?")
    return notes


def vertical_of_crs(crs_text: str) -> Optional[VerticalReference]:
    """The vertical reference a CRS (WKT, "EPSG:n" or any pyproj input)
    states for its heights: the geoid of a compound CRS's vertical part
    (EGM96, EGM2008), the ellipsoid for a geographic 3D CRS, None when it
    states none (a 2D CRS).

    Raises
    ------
    DemError
        For a vertical CRS other than the two geoids (named).
    """
    from pyproj import CRS

    if not crs_text:
        return None
    crs = CRS.from_user_input(crs_text)
    if crs.is_compound and len(crs.sub_crs_list) > 1:
        vert = crs.sub_crs_list[1]
        code = vert.to_epsg()
        for ref, epsg in GEOID_EPSG.items():
            if code == epsg or ref.name in vert.name.replace(" ", "").upper():
                return ref
        raise DemError(f"The vertical CRS {vert.name} (EPSG:{code}) is not supported: "
                       "choose the ellipsoid, EGM96 or EGM2008 explicitly.")
    if crs.is_geographic and len(crs.axis_info) == 3:
        return VerticalReference.ELLIPSOID
    return None


def detect_vertical(ds):
    """The vertical reference of an open GDAL DEM, and a sentence saying how
    it was found: its compound CRS's vertical part (EGM96, EGM2008), an
    ellipsoidal 3D CRS, the SRTM .hgt format (EGM96 by definition), or,
    without any, the ellipsoid (assumed, and said so).

    Raises
    ------
    DemError
        For a vertical CRS other than the two geoids (named).
    """
    from pyproj import CRS

    srs = ds.GetSpatialRef()
    wkt = srs.ExportToWkt(["FORMAT=WKT2_2018"]) if srs is not None else ""
    crs = CRS.from_wkt(wkt) if wkt else None
    if crs is not None and crs.is_compound and len(crs.sub_crs_list) > 1:
        vert = crs.sub_crs_list[1]
        code = vert.to_epsg()
        for ref, epsg in GEOID_EPSG.items():
            if code == epsg or ref.name in vert.name.replace(" ", "").upper():
                return ref, f"DEM heights: {ref.name} (the DEM's vertical CRS, {vert.name})."
        raise DemError(f"The DEM's vertical CRS {vert.name} (EPSG:{code}) is not supported: "
                       "choose the ellipsoid, EGM96 or EGM2008 explicitly.")
    if crs is not None and crs.is_geographic and len(crs.axis_info) == 3:
        return VerticalReference.ELLIPSOID, ("DEM heights: WGS84 ellipsoid (the DEM's CRS is "
                                             f"ellipsoidal 3D, {crs.name}).")
    if ds.GetDriver().ShortName == "SRTMHGT":
        return VerticalReference.EGM96, ("DEM heights: EGM96 (an SRTM .hgt tile: the format's "
                                         "heights are above the EGM96 geoid).")
    return VerticalReference.ELLIPSOID, (
        "DEM heights: the DEM has no vertical CRS, so its heights are taken as above the WGS84 "
        "ellipsoid. SRTM, ASTER GDEM and Copernicus DEM heights are above a geoid (EGM96, "
        "EGM2008): choose it if this is one of them.")


def _fill_holes(heights: np.ndarray) -> int:
    """Fill the holes of a DEM grid in place: nodata (NaN) regions enclosed
    by valid heights, interpolated by GDAL's inverse-distance fill from
    their rim. Nodata that reaches the grid's edge is missing cover, not a
    hole: it stays NaN (points there get the fallback height). Returns the
    number of cells filled."""
    from scipy import ndimage

    void = ~np.isfinite(heights)
    if not void.any() or void.all():
        return 0
    labels, n = ndimage.label(void)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    holes = void & ~np.isin(labels, edge)
    if not holes.any():
        return 0
    from osgeo import gdal

    gdal.UseExceptions()
    rows, cols = heights.shape
    ds = gdal.GetDriverByName("MEM").Create("", cols, rows, 1, gdal.GDT_Float64)
    band = ds.GetRasterBand(1)
    band.WriteArray(np.where(void, 0.0, heights))
    mask = gdal.GetDriverByName("MEM").Create("", cols, rows, 1, gdal.GDT_Byte)
    mask.GetRasterBand(1).WriteArray((~holes).astype(np.uint8))
    distance = int(max(rows, cols))
    gdal.FillNodata(band, mask.GetRasterBand(1), distance, 0)
    filled = band.ReadAsArray()
    heights[holes] = filled[holes]
    return int(holes.sum())


def write_geotiff(path: str, heights: np.ndarray, geotransform, epsg: int = 4326,
                  nodata: float = -32768.0) -> None:
    """Write a float32 DEM GeoTIFF (heights in metres; NaN written as nodata)."""
    from osgeo import gdal, osr

    gdal.UseExceptions()
    rows, cols = heights.shape
    ds = gdal.GetDriverByName("GTiff").Create(path, cols, rows, 1, gdal.GDT_Float32,
                                              options=["COMPRESS=DEFLATE", "PREDICTOR=3",
                                                       "TILED=YES"])
    ds.SetGeoTransform(tuple(geotransform))
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    ds.SetProjection(srs.ExportToWkt())
    band = ds.GetRasterBand(1)
    band.SetNoDataValue(nodata)
    band.WriteArray(np.where(np.isfinite(heights), heights, nodata).astype(np.float32))
    ds.FlushCache()
    ds = None
