"""Writing a simulated block in the project's own input formats.

Layout of the output folder:

* ``images/<image_id>.vrt``: RPC-only VRT "images" (empty band, real size);
  with rendered pixels ``images/<image_id>.tif`` (RPCs in TIFF tags) and
  ``truth/<image_id>.tif``, the ground point of every pixel
  (:class:`render.PixelTruth`: lon, lat at nodes every 16 pixels, bilinear
  in between as rendered);
* ``dems/<name>.tif``: reference DEMs (EPSG:4326, metres above the ellipsoid);
* ``measurements.csv``: point_id, image_id, sample, line (RPC pixels);
* ``gcps.gpkg``: the default control points (point_id, height; PointZ);
* ``checkpoints.gpkg``: the other surveyed points; ``surveyed.gpkg``: all;
* ``truth.gpkg``: every point's true position and role;
* ``block.json``: the spec, RPC fit errors, vendor errors at GCPs, DEM errors.

Everything is written into a temporary folder first and moved into place at
the end, so a failed run leaves no partial block behind.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile

import numpy as np

from ..geometry import detmath as dm
from ..geometry.dem import write_geotiff
from ..geometry.rpcformats import write_rpc_vrt
from .block import SimulatedBlock


def write_rpc_only_vrt(path, metadata, width, height):
    """An RPC-only VRT "image": an empty band of ``width`` x ``height`` pixels
    and ``metadata`` (GDAL RPC domain strings). GDAL and QGIS open it."""
    write_rpc_vrt(path, metadata, width, height)


def _rpc_tif(path, im, terrain, texture, truth_path):
    """A GeoTIFF image of rendered pixels with the vendor RPCs in TIFF tags,
    and the ground point of its pixels in ``truth_path`` (PixelTruth)."""
    from osgeo import gdal

    from .render import radiometry, render

    gdal.UseExceptions()
    gain, offset = radiometry(im.image_id, im.pass_name, texture.seed)
    pixels, truth = render(im.true_camera, terrain, texture, gain=gain, offset=offset,
                           with_truth=True)
    truth.write(truth_path, im.image_id)
    ds = gdal.GetDriverByName("GTiff").Create(path, pixels.shape[1], pixels.shape[0], 1,
                                              gdal.GDT_Byte, options=["COMPRESS=DEFLATE"])
    ds.SetMetadata(im.rpc.to_metadata(), "RPC")
    ds.GetRasterBand(1).WriteArray(pixels)
    ds.FlushCache()
    ds = None


def write_points(path, layer_name, point_id, lon, lat, h, extra=None):
    """A GeoPackage PointZ layer in EPSG:4326 (Z and ``height``: metres above
    the WGS84 ellipsoid) with point_id, height and optional extra fields."""
    from osgeo import ogr, osr

    ogr.UseExceptions()
    drv = ogr.GetDriverByName("GPKG")
    ds = drv.CreateDataSource(path)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(4326)
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    layer = ds.CreateLayer(layer_name, srs, ogr.wkbPoint25D)
    layer.CreateField(ogr.FieldDefn("point_id", ogr.OFTString))
    layer.CreateField(ogr.FieldDefn("height", ogr.OFTReal))
    extra = extra or {}
    for name, values in extra.items():
        kind = ogr.OFTString if np.asarray(values).dtype.kind in "US" else ogr.OFTReal
        layer.CreateField(ogr.FieldDefn(name, kind))
    ds.StartTransaction()
    for k in range(len(point_id)):
        f = ogr.Feature(layer.GetLayerDefn())
        f.SetField("point_id", str(point_id[k]))
        f.SetField("height", float(h[k]))
        for name, values in extra.items():
            v = values[k]
            f.SetField(name, str(v) if isinstance(v, (str, np.str_)) else float(v))
        g = ogr.Geometry(ogr.wkbPoint25D)
        g.AddPoint(float(lon[k]), float(lat[k]), float(h[k]))
        f.SetGeometry(g)
        layer.CreateFeature(f)
    ds.CommitTransaction()
    ds = None


def summary(block: SimulatedBlock) -> dict:
    """Figures that describe the block: RPC fit errors, vendor errors at the
    surveyed points (pixels and metres), DEM errors (metres)."""
    from ..geometry.dem import Dem

    m = block.measurements
    index = {p: k for k, p in enumerate(block.point_id.tolist())}
    pidx = np.array([index[p] for p in m.point_id.tolist()])
    surveyed = block.role[pidx] == "surveyed"
    images = []
    for im in block.images:
        sel = (m.image_id == im.image_id) & surveyed
        k = pidx[sel]
        s, l = im.rpc.project(block.true_lon[k], block.true_lat[k], block.true_h[k])
        err = dm.hypot(s - block.true_sample[sel], l - block.true_line[sel])
        gsd = float(np.mean([c.gsd for c in block.spec.cameras if c.name == im.camera]))
        images.append({
            "image_id": im.image_id, "pass": im.pass_name, "camera": im.camera, "scene": im.scene,
            "width": im.true_camera.width, "height": im.true_camera.height,
            "tilt_deg": im.true_camera.tilt, "pointing_deg": im.true_camera.pointing,
            "rpc_fit_max_px": im.fit_max_error, "rpc_fit_rms_px": im.fit_rms_error,
            "vendor_error_rms_px": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
            "vendor_error_rms_m": float(np.sqrt(np.mean(err ** 2)) * gsd) if err.size else None,
            "n_measurements": int((m.image_id == im.image_id).sum()),
        })
    dems = {}
    for name, (z, gt, spec) in block.dems.items():
        dem = Dem(heights=z, geotransform=gt, crs_wkt="", path=name)
        at_pts = dem.sample(block.true_lon, block.true_lat) - block.true_h
        rng = np.random.default_rng(0)
        rows = rng.integers(0, z.shape[0], 100_000)
        cols = rng.integers(0, z.shape[1], 100_000)
        lon = gt[0] + (cols + 0.5) * gt[1]
        lat = gt[3] + (rows + 0.5) * gt[5]
        grid = z[rows, cols] - block.terrain.height(lon, lat)
        dems[name] = {"spacing_arcsec": spec.spacing_arcsec, "shape": list(z.shape),
                      "rms_error_at_points_m": float(np.sqrt(np.nanmean(at_pts ** 2))),
                      "rms_error_grid_m": float(np.sqrt(np.mean(grid ** 2))),
                      "bias_m": spec.bias, "noise_sigma_m": spec.noise_sigma}
    spec = dataclasses.asdict(block.spec)
    return {"spec": spec, "images": images, "dems": dems,
            "n_points": int(block.point_id.size), "n_measurements": len(m),
            "height_range_m": [float(block.true_h.min()), float(block.true_h.max())],
            "timings_s": block.timings}


def write_block(block: SimulatedBlock, folder: str, render_pixels: bool = False) -> dict:
    """Write ``block`` into ``folder`` (created); returns the paths written.

    With ``render_pixels`` the images are GeoTIFFs (RPCs in TIFF tags) holding
    a textured ground seen by the true camera, instead of RPC-only VRTs.
    Files are written to a temporary sibling folder and moved into ``folder``
    only when all of them are complete.
    """
    folder = os.path.abspath(folder)
    parent = os.path.dirname(folder)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".rpcblock-sim-", dir=parent)
    try:
        paths = _write_all(block, tmp, render_pixels)
        os.makedirs(folder, exist_ok=True)
        final = {}
        for key, rel in paths.items():
            if isinstance(rel, dict):
                final[key] = {}
                for k2, r2 in rel.items():
                    final[key][k2] = _move(tmp, folder, r2)
            else:
                final[key] = _move(tmp, folder, rel)
        return final
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _move(tmp, folder, rel):
    dst = os.path.join(folder, rel)
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    os.replace(os.path.join(tmp, rel), dst)
    return dst


def _write_all(block, root, render_pixels=False):
    paths = {"images": {}, "dems": {}}
    os.makedirs(os.path.join(root, "images"))
    os.makedirs(os.path.join(root, "dems"))
    texture = block_texture(block) if render_pixels else None
    if render_pixels:
        os.makedirs(os.path.join(root, "truth"))
        paths["pixel_truth"] = {}
    for im in block.images:
        if texture is None:
            rel = os.path.join("images", im.image_id + ".vrt")
            write_rpc_only_vrt(os.path.join(root, rel), im.rpc.to_metadata(), im.true_camera.width,
                               im.true_camera.height)
        else:
            rel = os.path.join("images", im.image_id + ".tif")
            truth = os.path.join("truth", im.image_id + ".tif")
            _rpc_tif(os.path.join(root, rel), im, block.terrain, texture,
                     os.path.join(root, truth))
            paths["pixel_truth"][im.image_id] = truth
        paths["images"][im.image_id] = rel
    for name, (z, gt, _) in block.dems.items():
        rel = os.path.join("dems", name + ".tif")
        write_geotiff(os.path.join(root, rel), z, gt)
        paths["dems"][name] = rel
    m = block.measurements
    with open(os.path.join(root, "measurements.csv"), "w", encoding="utf-8") as f:
        f.write("point_id,image_id,sample,line\n")
        for p, i, s, l in zip(m.point_id, m.image_id, m.sample, m.line):
            f.write(f"{p},{i},{s:.4f},{l:.4f}\n")
    paths["measurements"] = "measurements.csv"
    surveyed = block.role == "surveyed"
    for name, mask in (("gcps", surveyed & block.control), ("checkpoints", surveyed & ~block.control),
                       ("surveyed", surveyed)):
        rel = name + ".gpkg"
        write_points(os.path.join(root, rel), name, block.point_id[mask], block.survey_lon[mask],
                     block.survey_lat[mask], block.survey_h[mask])
        paths[name] = rel
    write_points(os.path.join(root, "truth.gpkg"), "truth", block.point_id, block.true_lon,
                 block.true_lat, block.true_h, extra={"role": block.role.astype(str),
                                                      "control": block.control.astype(float)})
    paths["truth"] = "truth.gpkg"
    with open(os.path.join(root, "block.json"), "w", encoding="utf-8") as f:
        json.dump(summary(block), f, indent=1, default=_jsonable)
    paths["summary"] = "block.json"
    return paths


def block_texture(block: SimulatedBlock):
    """The ground texture the block's images are rendered with."""
    from .render import Texture
    return Texture(block.spec.lon, block.spec.lat, block.spec.seed + 7)


def write_reference(block: SimulatedBlock, path: str, gsd: float, margin: float = 300.0,
                    gain: float = 0.85, offset: float = 25.0, gamma: float = 0.7,
                    noise: float = 2.0, seed: int = 5) -> str:
    """Write a reference orthoimage of the block's ground: a north-up
    GeoTIFF (uint8, one band) in the UTM zone of the block's centre (WGS84),
    ``gsd`` metres per pixel, covering the images' true footprints and
    ``margin`` metres around, with the texture the images are rendered with
    (:func:`render.render_orthoimage`: no relief displacement, so a pixel's
    position is exact) seen on another date (``gamma``, ``gain``,
    ``offset``, ``noise`` in grey levels). Returns ``path``."""
    from osgeo import gdal, osr
    from pyproj import Transformer

    from ..geometry.geodesy import transform_arrays
    from .render import render_orthoimage, trace_on_terrain
    gdal.UseExceptions()
    epsg = (32600 if block.spec.lat >= 0 else 32700) + int((block.spec.lon + 180.0) // 6) + 1
    to_xy = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    to_ll = Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    xs, ys = [], []
    for im in block.images:
        cam = im.true_camera
        s = np.array([0, cam.width - 1, cam.width - 1, 0.0])
        l = np.array([0, 0, cam.height - 1, cam.height - 1.0])
        lon, lat = trace_on_terrain(cam, block.terrain, s, l)
        x, y = transform_arrays(to_xy, lon, lat)
        xs.append(x)
        ys.append(y)
    xs, ys = np.concatenate(xs), np.concatenate(ys)
    x0 = float(np.floor((xs.min() - margin) / gsd) * gsd)
    y0 = float(np.ceil((ys.max() + margin) / gsd) * gsd)
    width = int(np.ceil((xs.max() + margin - x0) / gsd))
    height = int(np.ceil((y0 - ys.min() + margin) / gsd))
    pixels = render_orthoimage(block_texture(block), x0, y0, gsd, width, height,
                               lambda x, y: transform_arrays(to_ll, x, y), gain, offset,
                               gamma, noise, seed)
    tmp = path + ".part.tif"
    ds = gdal.GetDriverByName("GTiff").Create(tmp, width, height, 1, gdal.GDT_Byte,
                                              options=["COMPRESS=DEFLATE"])
    ds.SetGeoTransform((x0, gsd, 0.0, y0, 0.0, -gsd))
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    ds.SetProjection(srs.ExportToWkt())
    ds.GetRasterBand(1).WriteArray(pixels)
    ds.FlushCache()
    ds = None
    os.replace(tmp, path)
    return path


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)
