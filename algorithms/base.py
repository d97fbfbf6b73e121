"""Shared base of the rpcblock algorithms: translation, icon, common parameters
and the conversion of core errors into Processing errors."""

import contextlib
import math
import os
import re
import time

from qgis.core import (QgsProcessingAlgorithm, QgsProcessingException, QgsProcessingOutputHtml,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterField, QgsProcessingParameterFile,
                       QgsProcessingParameterMultipleLayers, QgsProcessingParameterRasterLayer)
from qgis.PyQt.QtCore import QCoreApplication
from qgis.PyQt.QtGui import QIcon

from ..core.errors import CancelledError, RpcBlockError
from ..core.geometry.rpcformats import image_list
from .compat import (FIELD_ANY, FILE_BEHAVIOR_FILE, FLAG_ADVANCED, SOURCE_FILE, SOURCE_RASTER,
                     SOURCE_VECTOR_ANY)
from .layers import preselect_measurement_layer, read_images

#: Files that travel with an input file and that rpcblock or GDAL write or
#: read beside it (suffixes added to its path without extension, or to its
#: whole path for ``.aux.xml``).
SIDECARS = ("_RPC.TXT", "_rpc.txt", ".RPB", ".rpb", ".geom", ".vrt", ".VRT")

ICON = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                    "icons", "rpcblock.svg")

PIXEL_HELP = ("Pixel coordinates: by default the centre of the first pixel is (0, 0), the RPC's "
              "own convention (and OpenCV's). Choose the corner convention for coordinates "
              "measured in GDAL or QGIS, where the centre of the first pixel is (0.5, 0.5).")


def _comma_separated(path):
    """Whether a CSV file's header is comma-separated (other separators, which
    GDAL detects, go through QGIS)."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            return "," in f.readline()
    except OSError:
        return False


def _with_settings_of(parameter, copy):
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
        return _with_settings_of(self, FieldWithDefault(
            self.name(), self.description(), self.defaultValue(),
            self.parentLayerParameterName(), self.dataType(), self.allowMultiple()))


class ImageLayers(QgsProcessingParameterMultipleLayers):
    """The images with RPCs: needed, but they may come from IMAGE_LIST
    instead, so an empty value passes this parameter's own check and the
    algorithm's check asks for one of the two (``image_sources``). Declared
    optional, the dialog called the images "[optional]"."""

    def checkValueIsAcceptable(self, value, context=None):  # noqa: N802 (QGIS API)
        if value is None or value == "" or value == []:
            return True
        return super().checkValueIsAcceptable(value, context)

    def clone(self):
        copy = ImageLayers(self.name(), self.description(), self.layerType(),
                           self.defaultValue())
        copy.setMinimumNumberInputs(self.minimumNumberInputs())
        return _with_settings_of(self, copy)


class RpcBlockAlgorithm(QgsProcessingAlgorithm):
    """Base class: subclasses set ``NAME``, ``GROUP_ID`` and implement the rest."""

    NAME = ""
    GROUP_ID = "adjustment"
    GROUPS = {"adjustment": "Block adjustment", "steps": "Block adjustment, one method",
              "tools": "Tools", "simulation": "Simulation",
              "tiepoints": "Tie points"}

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

    def tr(self, text):
        return QCoreApplication.translate("rpcblock", text)

    def createInstance(self):  # noqa: N802 (QGIS API)
        return type(self)()

    def name(self):
        return self.NAME

    def group(self):
        return self.tr(self.GROUPS[self.GROUP_ID])

    def groupId(self):  # noqa: N802 (QGIS API)
        return self.GROUP_ID

    def icon(self):
        return QIcon(ICON)

    def helpUrl(self):  # noqa: N802 (QGIS API)
        """The shipped HTML help page (help/<name>.html), opened by the
        dialog's Help button."""
        from qgis.PyQt.QtCore import QUrl

        from .helppages import help_path
        path = help_path(self.name())
        return QUrl.fromLocalFile(path).toString() if os.path.exists(path) else ""

    # ------------------------------------------------------- common inputs
    def addParameter(self, parameter, createOutput=True):  # noqa: N802,N803 (QGIS API)
        """QGIS's addParameter; real numbers show three decimals (six for
        thresholds below 0.01, whose spin boxes must take smaller values)
        instead of the spin box's fixed six."""
        from .compat import NUMBER_DOUBLE
        if parameter.type() == "number" and parameter.dataType() == NUMBER_DOUBLE and \
                "decimals" not in (parameter.metadata().get("widget_wrapper") or {}):
            default = parameter.defaultValue()
            small = isinstance(default, (int, float)) and 0 < abs(float(default)) < 0.01
            digits = 6 if small else 3
            meta = dict(parameter.metadata())
            meta["widget_wrapper"] = dict(meta.get("widget_wrapper") or {}, decimals=digits)
            parameter.setMetadata(meta)
        return super().addParameter(parameter, createOutput)

    def add_advanced(self, parameter):
        """Add ``parameter`` flagged advanced (shown under Advanced Parameters)."""
        parameter.setFlags(parameter.flags() | FLAG_ADVANCED)
        self.addParameter(parameter)

    def add_image_parameters(self):
        p = ImageLayers(self.IMAGES, self.tr("Images with RPCs"), layerType=SOURCE_RASTER)
        p.setHelp(self.tr("Raster layers carrying RPCs (TIFF tags, _RPC.TXT or .RPB sidecar, "
                          "DIMAP, VRT). The image id is the file's base name without extension. "
                          "For large blocks the images may come from a list file or a folder "
                          "instead (Advanced)."))
        self.addParameter(p)
        p = QgsProcessingParameterFile(
            self.IMAGE_LIST, self.tr("Images from a list file or a folder (large blocks)"),
            behavior=FILE_BEHAVIOR_FILE, optional=True,
            fileFilter="Image lists (*.txt *.lst);;All files (*)")
        p.setHelp(self.tr("Instead of, or besides, the image layers: a text file with one image "
                          "path per line (relative to the file's folder), or a folder whose "
                          "rasters are all taken. The RPCs are read through GDAL without "
                          "loading QGIS layers, which is much faster for hundreds of images."))
        self.add_advanced(p)

    def image_sources(self, parameters, context):
        """(paths, folder rasters): the image files of IMAGES and IMAGE_LIST,
        and those of them found by listing a folder (which may hold other
        rasters)."""
        sources, from_folder = [], set()
        if parameters.get(self.IMAGES) not in (None, "", []):
            sources = [layer.source() for layer in
                       self.parameterAsLayerList(parameters, self.IMAGES, context)]
        listed = parameters.get(self.IMAGE_LIST) \
            if self.parameterDefinition(self.IMAGE_LIST) is not None else None
        if listed not in (None, ""):
            path = self.parameterAsFile(parameters, self.IMAGE_LIST, context)
            try:
                paths, folder = image_list(path)
            except RpcBlockError as exc:
                raise QgsProcessingException(f"{self.IMAGE_LIST}: {exc}") from None
            sources += paths
            if folder:
                from_folder.update(paths)
        if not sources:
            raise QgsProcessingException(self.tr(
                "No image given: choose the images in 'Images with RPCs' (IMAGES), or a list "
                "file or a folder of images in 'Images from a list file or a folder' "
                "(IMAGE_LIST, under Advanced)."))
        return sources, from_folder

    def image_models(self, parameters, context, feedback=None):
        """RPC models of the images of IMAGES and IMAGE_LIST, by image id."""
        sources, from_folder = self.image_sources(parameters, context)
        return read_images(sources, feedback, skip_without_rpc=from_folder)

    def add_measurement_parameters(self):
        p = QgsProcessingParameterFeatureSource(
            self.MEASUREMENTS, self.tr("Image measurements"), types=[SOURCE_VECTOR_ANY])
        p.setHelp(self.tr("A table (CSV, GeoPackage table, any vector layer; geometry ignored) "
                          "with one row per point measured in an image."))
        preselect_measurement_layer(p)
        self.addParameter(p)
        for key, label, default, kind in (
                (self.POINT_ID_FIELD, "Point id field", "point_id", FIELD_ANY),
                (self.IMAGE_ID_FIELD, "Image id field", "image_id", FIELD_ANY),
                (self.SAMPLE_FIELD, "Sample (column) field, pixels", "sample", FIELD_ANY),
                (self.LINE_FIELD, "Line (row) field, pixels", "line", FIELD_ANY)):
            self.addParameter(FieldWithDefault(
                key, self.tr(label), defaultValue=default,
                parentLayerParameterName=self.MEASUREMENTS, type=kind))
        conv = QgsProcessingParameterEnum(
            self.PIXEL_CONVENTION, self.tr("Pixel convention of the measurements"),
            options=[self.tr("Centre of first pixel = (0, 0): RPC, OpenCV"),
                     self.tr("Corner of first pixel = (0, 0): GDAL, QGIS")],
            defaultValue=0)
        conv.setHelp(self.tr(PIXEL_HELP))
        self.addParameter(conv)

    def add_dem_parameters(self):
        dem = QgsProcessingParameterRasterLayer(self.DEM, self.tr("DEM"))
        dem.setHelp(self.tr("Elevation model in any CRS; first band; nodata respected."))
        self.addParameter(dem)
        vert = QgsProcessingParameterEnum(
            self.DEM_VERTICAL, self.tr("DEM heights are referenced to"),
            options=[self.tr("WGS84 ellipsoid"), self.tr("EGM96 geoid (SRTM, ASTER GDEM)"),
                     self.tr("EGM2008 geoid (Copernicus DEM)"),
                     self.tr("Auto: the DEM's vertical CRS")],
            defaultValue=3)
        vert.setHelp(self.tr("Geoid heights are converted to ellipsoidal heights through PROJ; "
                             "the run fails if the geoid grid is missing. Auto reads the DEM's "
                             "vertical CRS (SRTM .hgt tiles are EGM96); a DEM without one is "
                             "taken as ellipsoidal, and the log and the report say so."))
        self.addParameter(vert)

    #: Per algorithm name: whether its last run wrote an HTML output. Kept on
    #: the class: QGIS runs a copy of the dialog's algorithm.
    _html_written = {}

    def hasHtmlOutputs(self):  # noqa: N802 (QGIS API)
        """True only when the last run of this algorithm wrote an HTML
        output. QGIS's dialog asks this after every run and, for any
        algorithm that declares an HTML output (the report), says "HTML
        output has been generated" even after a failed run."""
        return bool(RpcBlockAlgorithm._html_written.get(self.name()))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS API)
        """Run :meth:`process`; an unexpected exception (a bug, a full disk)
        becomes a Processing error that says what failed, its traceback goes
        to the "rpcblock" tab of the message log, not to the user."""
        self.timings = {}
        RpcBlockAlgorithm._html_written[self.name()] = False
        announced = set(context.layersToLoadOnCompletion())
        files = self._output_files(parameters, context)
        try:
            result = self.process(parameters, context, feedback)
            html = [o.name() for o in self.outputDefinitions()
                    if isinstance(o, QgsProcessingOutputHtml)]
            RpcBlockAlgorithm._html_written[self.name()] = any(
                bool((result or {}).get(n)) for n in html)
            return result
        except Exception as exc:  # noqa: BLE001 (the last line of defence)
            import traceback

            failure = exc if isinstance(exc, QgsProcessingException) else None
            if failure is None:
                from qgis.core import Qgis, QgsMessageLog
                QgsMessageLog.logMessage(traceback.format_exc(), "rpcblock",
                                         Qgis.MessageLevel.Critical)
                failure = QgsProcessingException(self.tr(
                    "{} failed: {}: {}. If the inputs are right, this is a fault of rpcblock: "
                    "please report it (the details are in the 'rpcblock' tab of the log "
                    "messages).").format(self.displayName(), type(exc).__name__, exc))
            self._undo_outputs(context, announced, files)
        raise failure from None

    def _output_files(self, parameters, context):
        """{path: (inode, mtime, size) or None when missing} of the file
        outputs (not folders) of a run about to start."""
        files = {}
        for _d, path, folder in self.destination_paths(parameters, context):
            if not folder:
                real = os.path.realpath(path)
                try:
                    st = os.stat(real)
                    files[real] = (st.st_ino, st.st_mtime_ns, st.st_size)
                except OSError:
                    files[real] = None
        return files

    @staticmethod
    def _undo_outputs(context, announced, files):
        """After a failed run: nothing half-written stays. The file outputs
        this run created or changed are removed (with a GeoPackage's journal
        files), and the output layers its sinks announced are not loaded:
        QGIS's dialog would try to, and below the error list them as "not
        correctly generated". (Folder outputs are written in a scratch
        folder and moved in whole, see core.export.)"""
        for real, before in files.items():
            try:
                st = os.stat(real)
            except OSError:
                continue
            if before != (st.st_ino, st.st_mtime_ns, st.st_size):
                for name in (real, real + "-wal", real + "-shm", real + "-journal"):
                    with contextlib.suppress(OSError):
                        os.remove(name)
        context.setLayersToLoadOnCompletion(
            {k: v for k, v in context.layersToLoadOnCompletion().items() if k in announced})

    def process(self, parameters, context, feedback):
        """The algorithm's work (subclasses)."""
        raise NotImplementedError

    def output_sink(self, parameters, name, context, fields, geometry_type, crs):
        """parameterAsSink, with integers written as integers in CSV files
        (GDAL's CSV driver quotes a number of an integer field by default,
        and QGIS then reads the column as text), and a loaded layer named by
        the output's label where a model named it by an output id."""
        options = []
        dest = parameters.get(name)
        target = getattr(dest, "sink", None)
        target = target.staticValue() if target is not None else dest
        if str(target or "").lower().endswith(".csv"):
            options = ["STRING_QUOTING=IF_NEEDED"]
        sink, where = self.parameterAsSink(parameters, name, context, fields, geometry_type,
                                           crs, layerOptions=options)
        if where and context.willLoadLayerOnCompletion(where):
            # A model names its outputs' layers by the output's name, which
            # the shipped models keep as ids for scripts (ADJUSTED_POINTS);
            # the layers panel then showed those ids.
            details = context.layerToLoadOnCompletionDetails(where)
            if re.fullmatch(r"[A-Z][A-Z0-9_]*", details.name or ""):
                details.name = self.parameterDefinition(name).description()
        return sink, where

    @contextlib.contextmanager
    def stage(self, name):
        """Time the enclosed work as stage ``name`` (seconds, wall clock)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            timings = getattr(self, "timings", None)
            if timings is None:
                timings = self.timings = {}
            timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    def push_timings(self, feedback):
        """One log line with the time of every stage, in their order."""
        timings = getattr(self, "timings", None) or {}
        if timings:
            feedback.pushInfo("Timing: " + ", ".join(f"{k} {v:.2f} s"
                                                     for k, v in timings.items()))

    # ------------------------------------------------------- guards
    #: Folder outputs that receive <image id>.vrt and _RPC.TXT files: they
    #: must not be a folder of the input images.
    RPC_FOLDERS = ()

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS API)
        """QGIS's own checks, then rpcblock's: numbers finite, every output
        path writable and none an input, before any work starts."""
        try:
            self.check_input_files(parameters)
        except QgsProcessingException as exc:
            return False, str(exc)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        try:
            if self.parameterDefinition(self.IMAGE_LIST) is not None:
                self.image_sources(parameters, context)        # some image given
            self.check_numbers(parameters, context)
            self.check_output_paths(parameters, context)
        except QgsProcessingException as exc:
            return False, str(exc)
        return True, ""

    def check_input_files(self, parameters):
        """Input files given by path that are missing, empty or (rasters)
        unreadable, named with their parameter, before QGIS's generic
        "incorrect parameter value"."""
        for d in self.parameterDefinitions():
            if d.isDestination() or d.type() not in ("multilayer", "raster", "source", "vector",
                                                     "file"):
                continue
            value = parameters.get(d.name())
            values = value if isinstance(value, (list, tuple)) else [value]
            for v in values:
                if not isinstance(v, str) or not v or "|" in v or "://" in v or \
                        v.startswith(("memory:", "dbname", "postgres")):
                    continue
                looks_like_path = os.sep in v or os.path.splitext(v)[1] != ""
                if not looks_like_path:
                    continue          # a layer id or name of the project
                if not os.path.exists(v):
                    raise QgsProcessingException(self.tr("{} ({}): the file {} does not exist."
                                                         ).format(d.description(), d.name(), v))
                if os.path.isfile(v) and os.path.getsize(v) == 0:
                    raise QgsProcessingException(self.tr("{} ({}): the file {} is empty (0 "
                                                         "bytes).").format(d.description(),
                                                                           d.name(), v))
                raster = d.type() == "raster" or (d.type() == "multilayer" and
                                                  d.layerType() == SOURCE_RASTER)
                if raster and os.path.isfile(v):
                    from osgeo import gdal
                    gdal.UseExceptions()
                    try:
                        ok = gdal.Open(v) is not None
                    except RuntimeError as exc:
                        raise QgsProcessingException(self.tr(
                            "{} ({}): GDAL cannot read {}: {}").format(
                                d.description(), d.name(), v, exc)) from None
                    if not ok:
                        raise QgsProcessingException(self.tr(
                            "{} ({}): GDAL cannot read {}.").format(d.description(), d.name(), v))

    def check_numbers(self, parameters, context):
        """Every number parameter finite (NaN and infinity pass QGIS's range
        checks)."""
        for d in self.parameterDefinitions():
            if d.type() != "number" or parameters.get(d.name()) in (None, ""):
                continue
            v = self.parameterAsDouble(parameters, d.name(), context)
            if not math.isfinite(v):
                raise QgsProcessingException(self.tr(
                    "{} ({}) must be a finite number, not {}.").format(
                        d.description(), d.name(), parameters.get(d.name())))

    def input_files(self, parameters, context):
        """(real path -> parameter name) of every input file and of the
        sidecars beside it, and the set of the input images' folders."""
        files, image_folders = {}, set()
        for d in self.parameterDefinitions():
            if d.isDestination() or parameters.get(d.name()) in (None, "", []):
                continue
            kind = d.type()
            sources = []
            try:
                if kind == "multilayer" and d.layerType() == SOURCE_FILE:
                    sources = self.parameterAsFileList(parameters, d.name(), context)
                elif d.name() in (self.IMAGES, self.IMAGE_LIST):
                    if d.name() == self.IMAGE_LIST and parameters.get(self.IMAGES) not in \
                            (None, "", []):
                        continue                   # listed with IMAGES
                    sources = self.image_sources(parameters, context)[0]
                elif kind == "multilayer":
                    sources = [layer.source() for layer in
                               self.parameterAsLayerList(parameters, d.name(), context)]
                elif kind in ("raster", "vector", "source"):
                    layer = self.parameterAsLayer(parameters, d.name(), context)
                    sources = [layer.source()] if layer is not None else \
                        [str(parameters.get(d.name()))]
                elif kind == "file":
                    sources = [self.parameterAsFile(parameters, d.name(), context)]
            except Exception:     # an unreadable input is reported by the run itself
                continue
            for src in sources:
                path = str(src).split("|")[0]
                if not path or not os.path.exists(path):
                    continue
                real = os.path.realpath(path)
                files.setdefault(real, d.name())
                base = os.path.splitext(real)[0]
                for suffix in SIDECARS:
                    files.setdefault(base + suffix, d.name() + " (sidecar)")
                files.setdefault(real + ".aux.xml", d.name() + " (sidecar)")
                if d.name() in (self.IMAGES, self.IMAGE_LIST):
                    image_folders.add(os.path.dirname(real))
        return files, image_folders

    def destination_paths(self, parameters, context):
        """(definition, path, is a folder) of each output given as a local
        file or folder; outputs not asked for, memory layers and databases
        are left out."""
        from qgis.core import QgsProcessingContext

        # In a scratch context: parameterAsOutputLayer announces the layer
        # for loading after the run, and finding a path is no run.
        scratch = QgsProcessingContext()
        scratch.setProject(context.project())
        scratch.setExpressionContext(context.expressionContext())
        for d in self.destinationParameterDefinitions():
            value = parameters.get(d.name())
            if value in (None, ""):
                continue
            folder_output = d.type() == "folderDestination"
            if folder_output:
                path = self.parameterAsString(parameters, d.name(), scratch)
            elif d.type() == "fileDestination":
                path = self.parameterAsFileOutput(parameters, d.name(), scratch)
            else:
                path = self.parameterAsOutputLayer(parameters, d.name(), scratch)
            path = str(path or "").split("|")[0]
            if not path or path.startswith(("memory:", "TEMPORARY_OUTPUT")) or \
                    "://" in path or path.startswith(("postgres", "dbname")):
                continue
            yield d, path, folder_output

    def check_output_paths(self, parameters, context):
        """Refuse, before any work, an output that is an input (or its
        sidecar), a file output that is a folder or whose folder is missing
        or read-only, a folder output under a file or (``RPC_FOLDERS``) one
        of the images' folders, and two outputs on one path."""
        inputs, image_folders = self.input_files(parameters, context)
        seen = {}
        for d, path, folder_output in self.destination_paths(parameters, context):
            real = os.path.realpath(path)
            label = f"{d.description()} ({d.name()})"
            if real in inputs:
                raise QgsProcessingException(self.tr(
                    "{} would overwrite the input {}: {}. Choose another file.").format(
                        label, inputs[real], path))
            if real in seen:
                raise QgsProcessingException(self.tr("{} and {} are the same file: {}.").format(
                    seen[real], label, path))
            seen[real] = label
            if folder_output:
                if os.path.exists(real) and not os.path.isdir(real):
                    raise QgsProcessingException(self.tr(
                        "{}: {} is a file, not a folder.").format(label, path))
                if d.name() in self.RPC_FOLDERS and real in image_folders:
                    raise QgsProcessingException(self.tr(
                        "{}: {} is the folder of the input images; the refined RPCs would "
                        "replace their RPCs or sidecars. Choose another folder.").format(
                            label, path))
                self._check_creatable(real, label, path)
            else:
                if os.path.isdir(real):
                    raise QgsProcessingException(self.tr(
                        "{}: {} is a folder; give a file name.").format(label, path))
                parent = os.path.dirname(real)
                if not os.path.isdir(parent):
                    raise QgsProcessingException(self.tr(
                        "{}: the folder {} does not exist.").format(label, parent))
                if not os.access(parent, os.W_OK):
                    raise QgsProcessingException(self.tr(
                        "{}: the folder {} cannot be written.").format(label, parent))

    def _check_creatable(self, real, label, path):
        """A folder that exists and can be written, or can be created: its
        nearest existing ancestor is a writable folder."""
        probe = real
        while not os.path.exists(probe):
            probe = os.path.dirname(probe)
        if not os.path.isdir(probe):
            raise QgsProcessingException(self.tr(
                "{}: {} lies under the file {}.").format(label, path, probe))
        if not os.access(probe, os.W_OK):
            raise QgsProcessingException(self.tr(
                "{}: the folder {} cannot be written.").format(label, probe))

    # ------------------------------------------------------------ helpers
    def read_measurements(self, parameters, context, feedback, allow_duplicates=False):
        """The MEASUREMENTS layer with its field and pixel-convention parameters,
        as core Measurements in the RPC pixel convention."""
        from qgis.core import QgsProcessingException

        from ..core.geometry.rpc import PixelConvention
        from .layers import read_measurements

        raw = parameters.get(self.MEASUREMENTS)
        if isinstance(raw, str) and raw.lower().endswith(".csv") and os.path.isfile(raw) \
                and _comma_separated(raw):
            # A CSV file by its path (qgis_process, scripts): read directly,
            # without a QGIS feature per row.
            source = raw
        else:
            source = self.parameterAsSource(parameters, self.MEASUREMENTS, context)
        if source is None:
            raise QgsProcessingException("No measurements layer given.")
        return read_measurements(
            source, self.field_name(parameters, self.POINT_ID_FIELD, context),
            self.field_name(parameters, self.IMAGE_ID_FIELD, context),
            self.field_name(parameters, self.SAMPLE_FIELD, context),
            self.field_name(parameters, self.LINE_FIELD, context),
            PixelConvention(self.parameterAsEnum(parameters, self.PIXEL_CONVENTION, context)),
            feedback, allow_duplicates)

    def field_name(self, parameters, key, context):
        """Value of a field parameter, or its default name when left empty."""
        value = self.parameterAsString(parameters, key, context)
        return value or self.parameterDefinition(key).defaultValue()

    def stop_if_cancelled(self, feedback, where):
        """Raise the cancellation error when the user asked to cancel."""
        if feedback is not None and feedback.isCanceled():
            raise QgsProcessingException(self.tr("Cancelled ({}).").format(where))

    @staticmethod
    def progress_callback(feedback, start=0.0, span=100.0):
        """A core progress callback: sets progress, returns True on cancel."""
        def callback(fraction):
            feedback.setProgress(start + span * float(fraction))
            return feedback.isCanceled()
        return callback

    def run_core(self, fn, *args, **kwargs):
        """Call a core function, turning its typed errors into Processing
        errors. numpy's floating-point warnings stay out of the user's log:
        the core checks its results itself."""
        import warnings

        import numpy as np
        try:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                return fn(*args, **kwargs)
        except CancelledError as exc:
            raise QgsProcessingException(self.tr("Cancelled: {}").format(exc)) from None
        except RpcBlockError as exc:
            raise QgsProcessingException(str(exc)) from None
