"""Orthorectification through GDAL's warper with the images' (refined) RPCs
and a DEM, the DEM's vertical reference handled.

GDAL takes the DEM's values as ellipsoidal heights unless told the DEM's
vertical CRS (``RPC_DEM_SRS``); for geoid-referenced DEMs the compound CRS is
passed, after checking that PROJ has the geoid grid (no silent zero shift).
"""

from __future__ import annotations

import os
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


def orthorectify(image_path: str, dem_path: str, out_path: str, resolution: float,
                 epsg, vertical: VerticalReference = VerticalReference.ELLIPSOID,
                 bounds: Optional[Sequence[float]] = None, resampling: str = "bilinear") -> str:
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
                            transformerOptions=dem_srs_option(dem_path, vertical),
                            resampleAlg=resampling, outputBounds=bounds, dstNodata=0,
                            creationOptions=["COMPRESS=DEFLATE", "TILED=YES"])
    try:
        gdal.Warp(tmp, src, options=opts).FlushCache()
    except RuntimeError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise RpcError(f"GDAL could not orthorectify {image_path}: {exc}") from None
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
