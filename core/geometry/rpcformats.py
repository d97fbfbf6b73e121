"""RPC files GDAL does not read on their own: OSSIM/OTB ``.geom`` keyword
lists and DIMAP RPC XML files without their pixels.

Both are turned into GDAL ``RPC`` domain metadata (strings), in the RPC pixel
convention (centre of the first pixel = (0, 0)):

* ``.geom`` keyword lists (``line_off: 21109.5``, ``samp_num_coeff_00: ...``)
  are written 0-based, as GDAL's own RPC metadata: taken as they are.
* DIMAP ``Inverse_Model`` (ground to image) counts pixels from 1: LINE_OFF and
  SAMP_OFF lose one, as GDAL's DIMAP reader does.

:func:`write_rpc_vrt` makes a VRT of the model that QGIS and GDAL open as a
raster with RPCs, with or without pixels.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Optional

from ..errors import RpcError
from .rpc import COEFF_KEYS, SCALAR_KEYS, RpcModel, image_id_from_path

#: .geom keys of the scalar RPC fields (GDAL key -> keyword).
_GEOM_SCALARS = {k: ("long_off" if k == "LONG_OFF" else "long_scale" if k == "LONG_SCALE"
                     else k.lower()) for k in SCALAR_KEYS}


@dataclass(frozen=True)
class RpcFile:
    """An RPC read from a file.

    Attributes
    ----------
    metadata : dict
        GDAL ``RPC`` domain strings, RPC pixel convention.
    width, height : int or None
        Image size in pixels when the file states it.
    kind : str
        "geom" or "dimap".
    """

    metadata: dict
    width: Optional[int]
    height: Optional[int]
    kind: str


def is_rpc_file(path: str) -> bool:
    """True for a ``.geom`` keyword list or a DIMAP RPC XML."""
    low = path.lower()
    if low.endswith(".geom"):
        return True
    if low.endswith(".xml") and os.path.isfile(path):
        with open(path, "rb") as f:
            head = f.read(4096)
        return b"Dimap_Document" in head and b"Rational_Function_Model" in _read(path).encode()
    return False


def read_rpc_file(path: str) -> RpcFile:
    """Read a ``.geom`` or DIMAP RPC XML file (module docstring).

    Raises
    ------
    RpcError
        On a missing file, another format, or a missing field (named).
    """
    if not os.path.isfile(path):
        raise RpcError(f"RPC file {path} does not exist.")
    if path.lower().endswith(".geom"):
        return _read_geom(path)
    text = _read(path)
    if "Dimap_Document" in text and "<Inverse_Model>" in text:
        return _read_dimap(path, text)
    raise RpcError(f"{path} is neither an OSSIM .geom keyword list nor a DIMAP RPC XML file.")


def _read(path):
    with open(path, encoding="utf-8", errors="replace") as f:
        return f.read()


def _read_geom(path):
    kv = {}
    for line in _read(path).splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            kv[k.strip().lower()] = v.strip()
    md = {}
    for key, word in _GEOM_SCALARS.items():
        if word not in kv:
            raise RpcError(f"{path}: the keyword {word} (RPC field {key}) is missing.")
        md[key] = kv[word]
    for key in COEFF_KEYS:
        word = key.lower()
        try:
            md[key] = " ".join(kv[f"{word}_{i:02d}"] for i in range(20))
        except KeyError as exc:
            raise RpcError(f"{path}: the keyword {exc.args[0]} is missing.") from None
    width = height = None
    if "number_samples" in kv and "number_lines" in kv:
        width, height = int(float(kv["number_samples"])), int(float(kv["number_lines"]))
    return RpcFile(md, width, height, "geom")


def _tag(text, tag, path):
    m = re.search(f"<{tag}>([^<]+)</{tag}>", text)
    if m is None:
        raise RpcError(f"{path}: the DIMAP field {tag} is missing.")
    return m.group(1).strip()


def _read_dimap(path, text):
    inverse = text[text.index("<Inverse_Model>"):text.index("</Inverse_Model>")]
    md = {}
    for key in COEFF_KEYS:
        stem = key.replace("_COEFF", "")
        md[key] = " ".join(_tag(inverse, f"{stem}_COEFF_{i}", path) for i in range(1, 21))
    for key in SCALAR_KEYS:
        v = float(_tag(text, key, path))
        md[key] = repr(v - 1.0 if key in ("LINE_OFF", "SAMP_OFF") else v)
    width = height = None
    m = re.search(r"<Direct_Model_Validity_Domain>(.*?)</Direct_Model_Validity_Domain>", text,
                  re.S)
    if m is not None:
        dom = {k: float(_tag(m.group(1), k, path)) for k in
               ("FIRST_ROW", "FIRST_COL", "LAST_ROW", "LAST_COL")}
        # The domain is the image only when it starts at its first pixel;
        # some products extend it beyond the image.
        if dom["FIRST_ROW"] == 1 and dom["FIRST_COL"] == 1:
            width, height = int(dom["LAST_COL"]), int(dom["LAST_ROW"])
    return RpcFile(md, width, height, "dimap")


def crop_offset(ds):
    """(column, row) of a crop's first pixel in the full scene, from a raster
    without a CRS whose geotransform maps its pixels to full-scene sensor
    coordinates (unit pixels, rows down, no rotation, not at the origin);
    None otherwise."""
    gt = ds.GetGeoTransform(can_return_null=True)
    if gt is None or ds.GetProjection():
        return None
    if tuple(gt[1:3]) != (1.0, 0.0) or tuple(gt[4:6]) != (0.0, 1.0) or (gt[0], gt[3]) == (0, 0):
        return None
    return float(gt[0]), float(gt[3])


def shift_image_origin(metadata: dict, col0: float, row0: float) -> dict:
    """The RPC of a crop whose first pixel is (col0, row0) of the scene."""
    md = dict(metadata)
    md["SAMP_OFF"] = repr(float(md["SAMP_OFF"]) - col0)
    md["LINE_OFF"] = repr(float(md["LINE_OFF"]) - row0)
    return md


def write_rpc_vrt(path: str, metadata: dict, width: int, height: int,
                  pixels: Optional[str] = None) -> str:
    """A VRT with the RPC ``metadata``: over the bands of the raster
    ``pixels`` (its geotransform dropped: the image is in sensor geometry),
    or an empty band of ``width`` x ``height`` when there are no pixels.
    Written to a temporary name and renamed, so no half file is left."""
    from xml.sax.saxutils import escape

    items = "".join(f'    <MDI key="{escape(k)}">{escape(str(v))}</MDI>\n'
                    for k, v in metadata.items())
    bands = '  <VRTRasterBand dataType="Byte" band="1"/>\n'
    if pixels is not None:
        from osgeo import gdal
        gdal.UseExceptions()
        ds = gdal.Open(pixels)
        width, height = ds.RasterXSize, ds.RasterYSize
        rel = os.path.relpath(os.path.abspath(pixels), os.path.dirname(os.path.abspath(path)))
        bands = ""
        for b in range(1, ds.RasterCount + 1):
            dtype = gdal.GetDataTypeName(ds.GetRasterBand(b).DataType)
            bands += (f'  <VRTRasterBand dataType="{dtype}" band="{b}">\n'
                      f'    <SimpleSource><SourceFilename relativeToVRT="1">{escape(rel)}'
                      f'</SourceFilename><SourceBand>{b}</SourceBand>'
                      f'<SrcRect xOff="0" yOff="0" xSize="{width}" ySize="{height}"/>'
                      f'<DstRect xOff="0" yOff="0" xSize="{width}" ySize="{height}"/>'
                      '</SimpleSource>\n  </VRTRasterBand>\n')
    if width is None or height is None:
        raise RpcError(f"The image size for {path} is unknown: give it, or the pixels.")
    tmp = path + ".part"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(f'<VRTDataset rasterXSize="{int(width)}" rasterYSize="{int(height)}">\n'
                f'  <Metadata domain="RPC">\n{items}  </Metadata>\n{bands}</VRTDataset>\n')
    os.replace(tmp, path)
    return path


#: File name endings of rasters that may carry RPCs, looked for in an image
#: folder (compared without regard to case). Sidecars (_RPC.TXT, .RPB,
#: .geom, .aux.xml) belong to their raster and are not images of their own.
IMAGE_ENDINGS = (".tif", ".tiff", ".vrt", ".ntf", ".nitf", ".jp2", ".img")


def image_list(path: str) -> tuple:
    """The image files named by ``path``: every raster of a folder (sorted by
    name, not recursive), or the lines of a text file (one path per line;
    blank lines and lines starting with '#' skipped; relative paths are
    relative to the list file's folder).

    Returns (paths, from_folder). Raises RpcError when the folder holds no
    raster, or when a line of the list names no file (the message gives the
    line number)."""
    if os.path.isdir(path):
        names = sorted(n for n in os.listdir(path)
                       if n.lower().endswith(IMAGE_ENDINGS)
                       and os.path.isfile(os.path.join(path, n)))
        if not names:
            raise RpcError(f"The image folder {path} holds no raster (looked for "
                           f"{', '.join(IMAGE_ENDINGS)}).")
        return [os.path.join(path, n) for n in names], True
    base = os.path.dirname(os.path.abspath(path))
    out = []
    with open(path, encoding="utf-8-sig") as f:
        for number, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            p = line if os.path.isabs(line) else os.path.join(base, line)
            if not os.path.isfile(p):
                raise RpcError(f"Image list {path}, line {number}: no file {line}.")
            out.append(p)
    if not out:
        raise RpcError(f"The image list {path} names no image.")
    return out, False


def read_rpc(path: str, image_id: Optional[str] = None) -> RpcModel:
    """Read the RPCs of any raster GDAL opens (TIFF tags, ``_RPC.TXT``/``.RPB``
    sidecars, DIMAP, VRT ``<Metadata domain="RPC">``), of a raster with an
    OSSIM ``.geom`` sidecar of the same base name, or of a ``.geom`` / DIMAP
    RPC XML file alone (no pixels; its stated size).

    A raster with a ``.geom`` of the full scene whose geotransform (no CRS)
    maps its pixels to full-scene sensor coordinates is a crop: its model
    is the scene's, shifted to the crop's first pixel
    (:func:`crop_offset`); ``extra["CROP_OFFSET"]`` says so.

    Raises
    ------
    RpcError
        When GDAL cannot open the file, the raster has no RPCs, or they are
        malformed; the message names the file.
    """
    from osgeo import gdal


    source = path.split("|")[0]
    image_id = image_id or image_id_from_path(source)
    if is_rpc_file(source):
        f = read_rpc_file(source)
        return RpcModel.from_metadata(f.metadata, image_id, f.width, f.height, source=source)
    gdal.UseExceptions()
    try:
        ds = gdal.Open(source)
    except RuntimeError as exc:
        raise RpcError(f"Image '{image_id}': GDAL cannot open {source}: {exc}") from None
    if ds is None:
        raise RpcError(f"Image '{image_id}': GDAL cannot open {source}.")
    md = ds.GetMetadata("RPC") or {}
    if not md:
        sidecar = os.path.splitext(source)[0] + ".geom"
        if os.path.isfile(sidecar):
            md = dict(read_rpc_file(sidecar).metadata)
            crop = crop_offset(ds)
            if crop is not None:
                md = shift_image_origin(md, *crop)
                md["CROP_OFFSET"] = f"{crop[0]:g} {crop[1]:g}"
    if not md:
        raise RpcError(f"Image '{image_id}': the raster {source} carries no RPCs "
                       "(no RPC metadata domain, no _RPC.TXT, .RPB or .geom sidecar).")
    return RpcModel.from_metadata(md, image_id, ds.RasterXSize, ds.RasterYSize, source=source)
