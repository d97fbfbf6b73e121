"""Orthorectification through GDAL's warper with the images' (refined) RPCs
and a DEM, the DEM's vertical reference handled.

GDAL takes the DEM's values as ellipsoidal heights unless told the DEM's
vertical CRS (``RPC_DEM_SRS``); for geoid-referenced DEMs the compound CRS is
passed, after checking that PROJ has the geoid grid (no silent zero shift).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..errors import DemError, RpcError
from ..geometry.dem import GEOID_EPSG, VerticalReference, geoid_undulation


def dem_srs_option(dem_path: str, vertical: VerticalReference) -> list:
    """GDAL transformer options that describe the DEM's heights."""
    from osgeo import gdal, osr

    opts = [f"RPC_DEM={dem_path}", "RPC_DEMINTERPOLATION=bilinear"]
    if vertical is VerticalReference.AUTO:
        from osgeo import gdal

        from ..geometry.dem import detect_vertical
        gdal.UseExceptions()
        vertical, _ = detect_vertical(gdal.Open(dem_path))
    if vertical is VerticalReference.ELLIPSOID:
        return opts
    geoid_undulation([0.0], [0.0], vertical)          # raises if the grid is missing
    ds = gdal.Open(dem_path)
    srs = osr.SpatialReference(wkt=ds.GetProjection())
    srs.AutoIdentifyEPSG()
    code = srs.GetAuthorityCode(None)
    if not code:
        raise DemError(f"DEM {dem_path}: its CRS has no EPSG code, so its {vertical.name} heights "
                       "cannot be described to GDAL's warper; reproject it to an EPSG CRS.")
    return opts + [f"RPC_DEM_SRS=EPSG:{code}+{GEOID_EPSG[vertical]}"]


def dem_cover(rpc, dem, n: int = 9) -> float:
    """Share (0-1) of an image's footprint the DEM covers: an n x n grid of
    its pixels put at the DEM's median height (metres above the ellipsoid)
    and sampled on the DEM."""
    s, l = rpc.pixel_grid(n)
    loc = rpc.localize(s, l, np.full(s.size, dem.fallback_height))
    ok = loc.converged & np.isfinite(dem.sample(loc.lon, loc.lat))
    return float(np.mean(ok))


@dataclass(frozen=True)
class OrthoSize:
    """The size an orthoimage would have.

    Attributes
    ----------
    width, height : int
        Pixels.
    bounds : (xmin, ymin, xmax, ymax)
        The footprint in the target CRS (its units: metres, or degrees for
        a geographic CRS).
    geographic : bool
        Whether the target CRS is geographic (the resolution in degrees).
    """

    width: int
    height: int
    bounds: tuple
    geographic: bool

    @property
    def pixels(self) -> int:
        return self.width * self.height


def target_srs(epsg):
    """The osr.SpatialReference of a target CRS given as an EPSG code or any
    definition GDAL reads, lon/lat in that order for a geographic one."""
    from osgeo import osr
    osr.UseExceptions()
    srs = osr.SpatialReference()
    if isinstance(epsg, (int, np.integer)):
        srs.ImportFromEPSG(int(epsg))
    else:
        srs.SetFromUserInput(str(epsg))
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    return srs


def ortho_size(rpc, dem, resolution: float, epsg, bounds=None, n: int = 21) -> OrthoSize:
    """The size of an image's orthoimage at ``resolution`` (target CRS
    units), before any warping: the image's edge pixels (``n`` per side,
    RPC convention) put at the DEM's median height (metres above the
    ellipsoid) and taken into the target CRS ``epsg``, or the ``bounds``
    given (xmin, ymin, xmax, ymax in the target CRS)."""
    from osgeo import osr
    srs = target_srs(epsg)
    if bounds is None:
        s, l = rpc.pixel_grid(n)
        edge = (s == s.min()) | (s == s.max()) | (l == l.min()) | (l == l.max())
        loc = rpc.localize(s[edge], l[edge], np.full(int(edge.sum()), dem.fallback_height))
        ok = loc.converged
        if not ok.any():
            raise RpcError(f"Image '{rpc.image_id}': its footprint cannot be located (the RPC "
                           "does not invert at its edges).")
        wgs84 = osr.SpatialReference()
        wgs84.ImportFromEPSG(4326)
        wgs84.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
        to_target = osr.CoordinateTransformation(wgs84, srs)
        xy = np.array(to_target.TransformPoints(
            np.column_stack([loc.lon[ok], loc.lat[ok]]).tolist()))[:, :2]
        bounds = (*xy.min(axis=0), *xy.max(axis=0))
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    width = max(int(np.ceil((xmax - xmin) / resolution)), 0)
    height = max(int(np.ceil((ymax - ymin) / resolution)), 0)
    return OrthoSize(width, height, (xmin, ymin, xmax, ymax), bool(srs.IsGeographic()))


def orthorectify(image_path: str, dem_path: str, out_path: str, resolution: float,
                 epsg, vertical: VerticalReference = VerticalReference.ELLIPSOID,
                 bounds: Optional[Sequence[float]] = None, resampling: str = "bilinear",
                 height_unit: float = 1.0) -> str:
    """Warp one image (raster with RPCs) onto the DEM into a GeoTIFF.

    Parameters
    ----------
    resolution : float
        Output pixel size in units of the target CRS (metres for UTM).
    epsg : int or str
        Target CRS: an EPSG code, or any definition GDAL reads (WKT, PROJ
        string, "EPSG:n").
    bounds : (xmin, ymin, xmax, ymax), optional
        Output extent in the target CRS (default: the image's footprint).
    height_unit : float
        Metres per unit of the DEM's heights (0.3048 for a DEM in feet),
        which GDAL's RPC transformer multiplies them by.

    The output is written under a temporary name and renamed when complete.
    """
    from osgeo import gdal

    gdal.UseExceptions()
    src = gdal.Open(image_path)
    if src is None or not src.GetMetadata("RPC"):
        raise RpcError(f"{image_path} carries no RPCs; it cannot be orthorectified.")
    tmp = out_path + ".part.tif"
    dst = f"EPSG:{epsg}" if isinstance(epsg, (int, np.integer)) else str(epsg)
    opts = gdal.WarpOptions(format="GTiff", dstSRS=dst, xRes=resolution,
                            yRes=resolution, rpc=True,
                            transformerOptions=dem_srs_option(dem_path, vertical)
                            + ([f"RPC_HEIGHT_SCALE={height_unit!r}"] if height_unit != 1.0
                               else []),
                            resampleAlg=resampling, outputBounds=bounds, dstNodata=0,
                            creationOptions=["COMPRESS=DEFLATE", "TILED=YES"])
    try:
        out = gdal.Warp(tmp, src, options=opts)
        if out is None:
            raise RuntimeError(gdal.GetLastErrorMsg() or "no dataset written")
        out.FlushCache()
        out = None
    except RuntimeError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise RpcError(f"GDAL could not write the orthoimage {out_path} of {image_path}: "
                       f"{exc}") from None
    check = gdal.Open(tmp)
    try:
        # Nodata is 0: no valid pixel makes GDAL fail (or return 0).
        empty = check.GetRasterBand(1).ComputeRasterMinMax(False)[1] == 0
    except RuntimeError:
        empty = True
    check = None
    if empty:
        os.remove(tmp)
        raise RpcError(f"The orthoimage of {image_path} would be empty (every pixel nodata): the "
                       "DEM has no height under the image, or the image holds no data.")
    os.replace(tmp, out_path)
    return out_path
