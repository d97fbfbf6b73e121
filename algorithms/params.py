"""The parameters several algorithms share: kinds QGIS lacks (a column
that may be left out for its default, images that may come from a list
file instead, rasters given by path that are checked without being opened
as layers) and the groups of the images, the measurement table and the
DEM, each in the order the dialogs show it.

A group is a list of parameter definitions for the algorithm to add; its
keys are the constants below."""

import os

from qgis.core import (QgsProcessingParameterEnum, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterField, QgsProcessingParameterFile,
                       QgsProcessingParameterMultipleLayers, QgsProcessingParameterRasterLayer)

from .compat import (FIELD_ANY, FILE_BEHAVIOR_FILE, FLAG_ADVANCED, FLAG_OPTIONAL, NUMBER_DOUBLE,
                     SOURCE_RASTER, SOURCE_VECTOR_ANY)
from .i18n import tr
from .layers import preselect_measurement_layer

IMAGES = "IMAGES"
IMAGE_LIST = "IMAGE_LIST"
MEASUREMENTS = "MEASUREMENTS"
POINT_ID_FIELD = "POINT_ID_FIELD"
IMAGE_ID_FIELD = "IMAGE_ID_FIELD"
SAMPLE_FIELD = "SAMPLE_FIELD"
LINE_FIELD = "LINE_FIELD"
PIXEL_CONVENTION = "PIXEL_CONVENTION"
DEM = "DEM"
DEM_VERTICAL = "DEM_VERTICAL"

PIXEL_HELP = ("Pixel coordinates: by default the centre of the first pixel is (0, 0), the RPC's "
              "own convention (and OpenCV's). Choose the corner convention for coordinates "
              "measured in GDAL or QGIS, where the centre of the first pixel is (0.5, 0.5).")


def with_settings_of(parameter, copy):
    """``copy`` (a new parameter of the same kind) with the flags, help and
    metadata of ``parameter``: what a Python subclass's clone() must carry
    over, QGIS's own clone() copying only the C++ base."""
    copy.setFlags(parameter.flags())
    copy.setHelp(parameter.help())
    copy.setMetadata(parameter.metadata())
    return copy


class FieldWithDefault(QgsProcessingParameterField):
    """A mandatory field parameter that may be left out when it has a
    default (the column name the outputs of rpcblock use).

    QGIS before 3.28.11 / 3.34 refuses a missing value of a mandatory field
    parameter even when it has a default: ``processing.run`` and
    ``qgis_process`` then stop with "mandatory parameters not specified".
    Declaring the parameter optional avoided that but made the dialog call a
    needed column "[optional]"; this check takes the default instead, as
    newer QGIS does itself."""

    def checkValueIsAcceptable(self, value, context=None):  # noqa: N802 (QGIS API)
        if value is None or value == "" or value == []:
            value = self.defaultValue()
        return super().checkValueIsAcceptable(value, context)

    def clone(self):
        return with_settings_of(self, FieldWithDefault(
            self.name(), self.description(), self.defaultValue(),
            self.parentLayerParameterName(), self.dataType(), self.allowMultiple()))


def is_file_path(value):
    """Whether a parameter value is the path of an existing file (not a
    layer id or name, nor a layer, nor a URI with options)."""
    return isinstance(value, str) and "|" not in value and os.path.isfile(value)


def raster_files(value):
    """Whether a raster parameter's value is one file or a list of files,
    given by path. QGIS checks such a value by making a layer of each file,
    and a raster layer computes the raster's statistics, which GDAL keeps
    beside the file (``.aux.xml``) or writes into a VRT: the parameters
    below accept them as files instead, which the algorithm's own check
    opens with GDAL (``guards.check_input_files``)."""
    values = value if isinstance(value, (list, tuple)) else [value]
    return bool(values) and all(is_file_path(v) for v in values)


def _file_literal(value):
    """A raster value given by path (one path or a list of them) as the
    Python literal QGIS logs, written without opening the files as layers
    (QGIS's own ``valueAsPythonString`` makes a layer of each: see
    :func:`raster_files`)."""
    from qgis.core import QgsProcessingUtils
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(QgsProcessingUtils.stringToPythonLiteral(v) for v in value) + "]"
    return QgsProcessingUtils.stringToPythonLiteral(value)


class RasterFiles(QgsProcessingParameterMultipleLayers):
    """A multiple-raster parameter whose files given by path are neither
    opened as layers to be checked nor to be logged (:func:`raster_files`)."""

    def checkValueIsAcceptable(self, value, context=None):  # noqa: N802 (QGIS API)
        if raster_files(value):
            return len(value) >= self.minimumNumberInputs() if isinstance(value, (list, tuple)) \
                else self.minimumNumberInputs() <= 1
        return super().checkValueIsAcceptable(value, context)

    def valueAsPythonString(self, value, context):  # noqa: N802 (QGIS API)
        if raster_files(value):
            return _file_literal(value)
        return super().valueAsPythonString(value, context)

    def clone(self):
        copy = type(self)(self.name(), self.description(), self.layerType(), self.defaultValue())
        copy.setMinimumNumberInputs(self.minimumNumberInputs())
        return with_settings_of(self, copy)


class ImageLayers(RasterFiles):
    """The images with RPCs: needed, but they may come from IMAGE_LIST
    instead, so an empty value passes this parameter's own check and the
    algorithm's check asks for one of the two (``inputs.image_sources``).
    Declared optional, the dialog called the images "[optional]"."""

    def checkValueIsAcceptable(self, value, context=None):  # noqa: N802 (QGIS API)
        if value is None or value == "" or value == []:
            return True
        return super().checkValueIsAcceptable(value, context)


class RasterFile(QgsProcessingParameterRasterLayer):
    """A raster layer parameter whose file given by path is neither opened
    as a layer to be checked nor to be logged (:func:`raster_files`; a model
    logs each step's parameters)."""

    def checkValueIsAcceptable(self, value, context=None):  # noqa: N802 (QGIS API)
        if raster_files(value):
            return True
        return super().checkValueIsAcceptable(value, context)

    def valueAsPythonString(self, value, context):  # noqa: N802 (QGIS API)
        if raster_files(value):
            return _file_literal(value)
        return super().valueAsPythonString(value, context)

    def clone(self):
        return with_settings_of(self, RasterFile(self.name(), self.description(),
                                                  self.defaultValue(),
                                                  bool(self.flags() & FLAG_OPTIONAL)))


def advanced(parameter):
    """``parameter`` flagged advanced (shown under Advanced Parameters)."""
    parameter.setFlags(parameter.flags() | FLAG_ADVANCED)
    return parameter


def with_decimals(parameter):
    """``parameter``; a real number shows three decimals (six for a default
    below 0.01, whose spin box must take smaller values) instead of the spin
    box's fixed six."""
    if parameter.type() == "number" and parameter.dataType() == NUMBER_DOUBLE and \
            "decimals" not in (parameter.metadata().get("widget_wrapper") or {}):
        default = parameter.defaultValue()
        small = isinstance(default, (int, float)) and 0 < abs(float(default)) < 0.01
        meta = dict(parameter.metadata())
        meta["widget_wrapper"] = dict(meta.get("widget_wrapper") or {}, decimals=6 if small else 3)
        parameter.setMetadata(meta)
    return parameter


def image_parameters():
    """IMAGES, and IMAGE_LIST (advanced) for large blocks."""
    images = ImageLayers(IMAGES, tr("Images with RPCs"), layerType=SOURCE_RASTER)
    images.setHelp(tr("Raster layers carrying RPCs (TIFF tags, _RPC.TXT or .RPB sidecar, "
                      "DIMAP, VRT). The image id is the file's base name without extension. "
                      "For large blocks the images may come from a list file or a folder "
                      "instead (Advanced)."))
    listed = QgsProcessingParameterFile(
        IMAGE_LIST, tr("Images from a list file or a folder (large blocks)"),
        behavior=FILE_BEHAVIOR_FILE, optional=True,
        fileFilter="Image lists (*.txt *.lst);;All files (*)")
    listed.setHelp(tr("Instead of, or besides, the image layers: a text file with one image "
                      "path per line (relative to the file's folder), or a folder whose "
                      "rasters are all taken. The RPCs are read through GDAL without "
                      "loading QGIS layers, which is much faster for hundreds of images."))
    return [images, advanced(listed)]


def measurement_parameters():
    """MEASUREMENTS, its four columns and PIXEL_CONVENTION."""
    table = QgsProcessingParameterFeatureSource(
        MEASUREMENTS, tr("Image measurements"), types=[SOURCE_VECTOR_ANY])
    table.setHelp(tr("A table (CSV, GeoPackage table, any vector layer; geometry ignored) "
                     "with one row per point measured in an image."))
    preselect_measurement_layer(table)
    columns = [FieldWithDefault(key, tr(label), defaultValue=default,
                                parentLayerParameterName=MEASUREMENTS, type=FIELD_ANY)
               for key, label, default in (
                   (POINT_ID_FIELD, "Point id field", "point_id"),
                   (IMAGE_ID_FIELD, "Image id field", "image_id"),
                   (SAMPLE_FIELD, "Sample (column) field, pixels", "sample"),
                   (LINE_FIELD, "Line (row) field, pixels", "line"))]
    convention = QgsProcessingParameterEnum(
        PIXEL_CONVENTION, tr("Pixel convention of the measurements"),
        options=[tr("Centre of first pixel = (0, 0): RPC, OpenCV"),
                 tr("Corner of first pixel = (0, 0): GDAL, QGIS")],
        defaultValue=0)
    convention.setHelp(tr(PIXEL_HELP))
    return [table] + columns + [convention]


def dem_parameters():
    """DEM and DEM_VERTICAL, the datum of its heights."""
    dem = RasterFile(DEM, tr("DEM"))
    dem.setHelp(tr("Elevation model in any CRS; first band; nodata respected."))
    vertical = QgsProcessingParameterEnum(
        DEM_VERTICAL, tr("DEM heights are referenced to"),
        options=[tr("WGS84 ellipsoid"), tr("EGM96 geoid (SRTM, ASTER GDEM)"),
                 tr("EGM2008 geoid (Copernicus DEM)"),
                 tr("Auto: the DEM's vertical CRS")],
        defaultValue=3)
    vertical.setHelp(tr("Geoid heights are converted to ellipsoidal heights through PROJ; "
                        "the run fails if the geoid grid is missing. Auto reads the DEM's "
                        "vertical CRS (SRTM .hgt tiles are EGM96); a DEM without one is "
                        "taken as ellipsoidal, and the log and the report say so."))
    return [dem, vertical]
