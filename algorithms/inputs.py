"""Readers of the shared parameter groups (``params``): the image files and
their RPC models, the measurement table and the DEM of a run, as the core's
types."""

import os

from qgis.core import QgsProcessingException

from ..core.errors import RpcBlockError
from ..core.geometry.rpc import PixelConvention
from ..core.geometry.rpcformats import image_list
from . import layers
from .i18n import tr
from .params import (DEM, DEM_VERTICAL, IMAGE_ID_FIELD, IMAGE_LIST, IMAGES, LINE_FIELD,
                     MEASUREMENTS, PIXEL_CONVENTION, POINT_ID_FIELD, SAMPLE_FIELD)


def image_sources(alg, parameters, context):
    """(paths, folder rasters): the image files of IMAGES and IMAGE_LIST,
    and those of them found by listing a folder (which may hold other
    rasters)."""
    sources, from_folder = [], set()
    if parameters.get(IMAGES) not in (None, "", []):
        sources = [layer.source() for layer in alg.parameterAsLayerList(parameters, IMAGES, context)]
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


def dem(alg, parameters, context):
    """The DEM with its heights above the WGS84 ellipsoid (core Dem)."""
    return layers.read_dem(alg.parameterAsRasterLayer(parameters, DEM, context),
                           alg.parameterAsEnum(parameters, DEM_VERTICAL, context))
