"""Readers of the shared parameter groups (``params``): the image files and
their RPC models, the measurement table and the DEM of a run, as the core's
types.

Inputs are read without writing beside them. A QGIS raster layer made from
a file computes the raster's statistics for its renderer, and GDAL keeps
them: in a ``.aux.xml`` file beside a GeoTIFF or an SRTM tile, inside the
file itself for a VRT (rewritten on closing). Rasters given by path are
therefore read by path (:func:`raster_sources`); layers are made only for
layer ids and names of the project, and then with GDAL's side files off
(:func:`untouched_inputs`)."""

import contextlib
import os

from qgis.core import QgsProcessingException

from ..core.errors import RpcBlockError
from ..core.geometry.dem import Dem, VerticalReference
from ..core.geometry.rpc import PixelConvention
from ..core.geometry.rpcformats import image_list
from . import layers
from .i18n import tr
from .params import (DEM, DEM_VERTICAL, IMAGE_ID_FIELD, IMAGE_LIST, IMAGES, LINE_FIELD,
                     MEASUREMENTS, PIXEL_CONVENTION, POINT_ID_FIELD, SAMPLE_FIELD, is_file_path)


@contextlib.contextmanager
def untouched_inputs():
    """GDAL's persistent auxiliary metadata (PAM: the ``.aux.xml`` files
    beside rasters) off in this thread inside the ``with`` block: the
    datasets opened there keep it off while they live, so statistics QGIS
    computes on them are not written beside the user's files. (A VRT keeps its
    statistics in itself; :func:`raster_sources` avoids those writes by
    making no layer of a file at all.)"""
    from osgeo import gdal
    before = gdal.GetThreadLocalConfigOption("GDAL_PAM_ENABLED", None)
    gdal.SetThreadLocalConfigOption("GDAL_PAM_ENABLED", "NO")
    try:
        yield
    finally:
        gdal.SetThreadLocalConfigOption("GDAL_PAM_ENABLED", before)


def stand_in_layers(alg, parameters, context):
    """Add to ``context``'s temporary layers, for each single-raster
    parameter of ``alg`` given as a file path, a layer that QGIS finds under
    that path (by its name) and whose making writes nothing: a VRT over the
    file held as text (GDAL never writes a VRT opened from its text),
    opened with GDAL's side files off.

    A model makes a layer of each of its raster inputs to offer their
    extents to its steps as variables, and a raster layer computes the
    raster's statistics, which GDAL keeps beside the file (``.aux.xml``) or
    in the file itself for a VRT, rewritten on closing. The steps themselves
    are given the path and read the file by path."""
    from osgeo import gdal
    from qgis.core import QgsRasterLayer
    gdal.UseExceptions()
    for definition in alg.parameterDefinitions():
        path = parameters.get(definition.name())
        if definition.type() != "raster" or not is_file_path(path):
            continue
        with untouched_inputs():
            try:
                xml = gdal.Translate("", path, format="VRT").GetMetadata("xml:VRT")[0]
            except RuntimeError:
                continue                    # the step that reads it says why
            layer = QgsRasterLayer(xml, path, "gdal")
        if layer.isValid():
            context.temporaryLayerStore().addMapLayer(layer)


def raster_sources(alg, parameters, key, context):
    """The file of each raster of the raster or multiple-raster parameter
    ``key``, in order: a path as it is, a layer (a project's layer id or
    name, a layer object) by its source. No layer is made of a path (see
    the module's docstring)."""
    value = parameters.get(key)
    if value in (None, "", []):
        return []
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    multiple = alg.parameterDefinition(key).type() == "multilayer"
    out = []
    for v in values:
        if is_file_path(v):
            out.append(v)
            continue
        with untouched_inputs():
            if multiple:
                found = alg.parameterAsLayerList({key: [v]}, key, context)
            else:
                found = [alg.parameterAsRasterLayer({key: v}, key, context)]
        found = [layer for layer in found if layer is not None]
        if not found:
            raise QgsProcessingException(tr(
                "{} ({}): '{}' is neither a raster file nor a raster layer of the "
                "project.").format(alg.parameterDefinition(key).description(), key, v))
        out += [layer.source() for layer in found]
    return out


def raster_source(alg, parameters, key, context):
    """The file of the raster parameter ``key`` (see :func:`raster_sources`),
    "" when not given."""
    found = raster_sources(alg, parameters, key, context)
    return found[0] if found else ""


def image_sources(alg, parameters, context):
    """(paths, folder rasters): the image files of IMAGES and IMAGE_LIST,
    and those of them found by listing a folder (which may hold other
    rasters)."""
    sources, from_folder = [], set()
    if parameters.get(IMAGES) not in (None, "", []):
        sources = raster_sources(alg, parameters, IMAGES, context)
    listed = parameters.get(IMAGE_LIST) if alg.parameterDefinition(IMAGE_LIST) is not None else None
    if listed not in (None, ""):
        path = alg.parameterAsFile(parameters, IMAGE_LIST, context)
        try:
            paths, folder = image_list(path)
        except RpcBlockError as exc:
            raise QgsProcessingException(f"{IMAGE_LIST}: {exc}") from None
        sources += paths
        if folder:
            from_folder.update(paths)
    if not sources:
        raise QgsProcessingException(tr(
            "No image given: choose the images in 'Images with RPCs' (IMAGES), or a list "
            "file or a folder of images in 'Images from a list file or a folder' "
            "(IMAGE_LIST, under Advanced)."))
    return sources, from_folder


def images(alg, parameters, context, feedback=None):
    """RPC models of the images of IMAGES and IMAGE_LIST, by image id."""
    sources, from_folder = image_sources(alg, parameters, context)
    return layers.read_images(sources, feedback, skip_without_rpc=from_folder)


def _comma_separated(path):
    """Whether a CSV file's header is comma-separated (other separators, which
    GDAL detects, go through QGIS)."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            return "," in f.readline()
    except OSError:
        return False


def field_name(alg, parameters, key, context):
    """Value of a field parameter, or its default name when left empty."""
    value = alg.parameterAsString(parameters, key, context)
    return value or alg.parameterDefinition(key).defaultValue()


def measurements(alg, parameters, context, feedback, allow_duplicates=False):
    """The MEASUREMENTS table with its column and pixel-convention parameters,
    as core Measurements in the RPC pixel convention."""
    raw = parameters.get(MEASUREMENTS)
    if isinstance(raw, str) and raw.lower().endswith(".csv") and os.path.isfile(raw) \
            and _comma_separated(raw):
        # A CSV file by its path (qgis_process, scripts): read directly,
        # without a QGIS feature per row.
        source = raw
    else:
        source = alg.parameterAsSource(parameters, MEASUREMENTS, context)
    if source is None:
        raise QgsProcessingException("No measurements layer given.")

    def column(key):
        return field_name(alg, parameters, key, context)
    return layers.read_measurements(
        source, column(POINT_ID_FIELD), column(IMAGE_ID_FIELD), column(SAMPLE_FIELD),
        column(LINE_FIELD),
        PixelConvention(alg.parameterAsEnum(parameters, PIXEL_CONVENTION, context)),
        feedback, allow_duplicates)


def dem(alg, parameters, context, models=None, unit=1.0):
    """The DEM with its heights above the WGS84 ellipsoid (core Dem);
    ``models`` (image_id -> RpcModel) the images it serves, under whose
    footprints its heights must be plausible (else anywhere in the file);
    ``unit`` metres per unit of the file's heights."""
    return read_dem_file(raster_source(alg, parameters, DEM, context),
                         alg.parameterAsEnum(parameters, DEM_VERTICAL, context), models, unit)


def read_dem_file(path, vertical_index, footprints=None, unit=1.0):
    """Core DEM of the raster file ``path``, heights above the WGS84
    ellipsoid; ``vertical_index`` as in the DEM_VERTICAL enum; ``footprints``
    (image_id -> RpcModel) the images it serves, under which alone its
    heights must be plausible, ``unit`` metres per unit of its heights (core
    Dem.open). A colour rendering (a map of the DEM, a hillshade in colour)
    is refused."""
    check_not_a_picture(path)
    try:
        return Dem.open(path, VerticalReference(int(vertical_index)), footprints=footprints,
                        unit=unit)
    except RpcBlockError as exc:
        raise QgsProcessingException(str(exc)) from None


def check_not_a_picture(path):
    """Refuse, naming it, a DEM file that holds colours instead of heights:
    a palette, a first band read as red, or three bands or more of 8-bit
    values (a DEM rendered in colour, exported from a map)."""
    from osgeo import gdal
    gdal.UseExceptions()
    with untouched_inputs():
        try:
            ds = gdal.Open(path)
        except RuntimeError:
            return                          # Dem.open says why
        band = ds.GetRasterBand(1)
        colour = band.GetColorInterpretation() in (gdal.GCI_PaletteIndex, gdal.GCI_RedBand)
        rgb = ds.RasterCount >= 3 and band.DataType == gdal.GDT_Byte
        if colour or rgb:
            raise QgsProcessingException(tr(
                "DEM {}: it holds colours, not heights ({} band(s) of {}, the first read as "
                "{}): a rendering of a DEM. Give the elevation raster itself (one band of "
                "heights in metres).").format(
                    path, ds.RasterCount, gdal.GetDataTypeName(band.DataType),
                    gdal.GetColorInterpretationName(band.GetColorInterpretation())))
