"""The checks before a run (``checkParameterValues``): input files that
exist and can be read, finite numbers, and output paths that can be written
and overwrite no input. Each check raises a QgsProcessingException that
names the parameter by its label and its id."""

import math
import os

from qgis.core import QgsProcessingException

from .compat import FILE_FOLDER, SOURCE_FILE, SOURCE_RASTER, SOURCE_VECTOR_POINT
from .i18n import tr
from .inputs import image_sources, raster_sources
from .layers import write_probe_error
from .outputs import destination_paths
from .params import IMAGE_LIST, IMAGES

#: Files that travel with an input file and that rpcblock or GDAL write or
#: read beside it (suffixes added to its path without extension, or to its
#: whole path for ``.aux.xml``).
SIDECARS = ("_RPC.TXT", "_rpc.txt", ".RPB", ".rpb", ".geom", ".vrt", ".VRT")


def check_input_files(alg, parameters):
    """Input files given by path that are missing, empty or (rasters)
    unreadable, named with their parameter, before QGIS's generic
    "incorrect parameter value"."""
    for d in alg.parameterDefinitions():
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
            _check_input_file(d, v)


#: Extensions of the text tables rpcblock reads (measurements, GCPs, image lists).
TEXT_TABLES = (".csv", ".txt", ".tsv", ".lst")


def _check_input_file(d, v):
    """The file ``v`` of parameter ``d`` exists, is not empty, is a folder
    where one is asked for, is a text table QGIS can read (not UTF-16), is
    a point layer where points are asked for and, for a raster, opens in
    GDAL."""
    label = f"{d.description()} ({d.name()})"
    if not os.path.exists(v):
        raise QgsProcessingException(tr("{} ({}): the file {} does not exist.").format(
            d.description(), d.name(), v))
    if d.type() == "file" and d.behavior() == FILE_FOLDER and not os.path.isdir(v):
        raise QgsProcessingException(tr(
            "{}: {} is a file, not a folder; give the folder itself.").format(label, v))
    if os.path.isfile(v) and v.lower().endswith(TEXT_TABLES):
        _check_text_encoding(label, v)
    if d.type() == "source" and os.path.isfile(v) and v.lower().endswith(TEXT_TABLES) and \
            set(d.dataTypes()) == {SOURCE_VECTOR_POINT}:
        _check_has_points(label, v)
    if os.path.isfile(v) and os.path.getsize(v) == 0:
        raise QgsProcessingException(tr("{} ({}): the file {} is empty (0 bytes).").format(
            d.description(), d.name(), v))
    raster = d.type() == "raster" or (d.type() == "multilayer" and
                                      d.layerType() == SOURCE_RASTER)
    if raster and os.path.isfile(v):
        from osgeo import gdal
        gdal.UseExceptions()
        try:
            ok = gdal.Open(v) is not None
        except RuntimeError as exc:
            raise QgsProcessingException(tr("{} ({}): GDAL cannot read {}: {}").format(
                d.description(), d.name(), v, exc)) from None
        if not ok:
            raise QgsProcessingException(tr("{} ({}): GDAL cannot read {}.").format(
                d.description(), d.name(), v))


def _check_text_encoding(label, path):
    """Refuse a UTF-16 or UTF-32 text file (a spreadsheet's "Unicode text"),
    which QGIS and GDAL read as no table, naming it."""
    with open(path, "rb") as f:
        head = f.read(4096)
    wide = head.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\0" in head
    if wide:
        raise QgsProcessingException(tr(
            "{}: {} is a UTF-16 text file (a spreadsheet's \"Unicode text\"), which QGIS "
            "reads as no table. Save it as \"CSV UTF-8 (comma delimited)\" and give that "
            "file.").format(label, path))


def _check_has_points(label, path):
    """Refuse a text table without geometry given as a point layer: QGIS
    would read no point from it."""
    from osgeo import ogr
    ogr.UseExceptions()
    try:
        ds = ogr.Open(path)
        layer = ds.GetLayer(0) if ds is not None else None
    except RuntimeError:
        return                              # reported by QGIS's own check
    if layer is not None and layer.GetGeomType() == ogr.wkbNone:
        fields = [layer.GetLayerDefn().GetFieldDefn(k).GetName()
                  for k in range(layer.GetLayerDefn().GetFieldCount())]
        raise QgsProcessingException(tr(
            "{}: {} is a table without geometry (columns {}), so it holds no point. Load it "
            "in QGIS as a delimited text layer with its X (longitude or easting), Y and Z "
            "fields and its CRS (Layer > Add Layer > Add Delimited Text Layer) and give that "
            "layer, or save the points as a GeoPackage.").format(
                label, path, ", ".join(fields[:8])))


def check_numbers(alg, parameters, context):
    """Every number parameter finite (NaN and infinity pass QGIS's range
    checks)."""
    for d in alg.parameterDefinitions():
        if d.type() != "number" or parameters.get(d.name()) in (None, ""):
            continue
        v = alg.parameterAsDouble(parameters, d.name(), context)
        if not math.isfinite(v):
            raise QgsProcessingException(tr("{} ({}) must be a finite number, not {}.").format(
                d.description(), d.name(), parameters.get(d.name())))


def _sources(alg, parameters, d, context):
    """The paths or sources an input parameter ``d`` names."""
    kind = d.type()
    if kind == "multilayer" and d.layerType() == SOURCE_FILE:
        return alg.parameterAsFileList(parameters, d.name(), context)
    if d.name() in (IMAGES, IMAGE_LIST):
        if d.name() == IMAGE_LIST and parameters.get(IMAGES) not in (None, "", []):
            return []                   # listed with IMAGES
        return image_sources(alg, parameters, context)[0]
    if kind == "raster" or (kind == "multilayer" and d.layerType() == SOURCE_RASTER):
        return raster_sources(alg, parameters, d.name(), context)
    if kind == "multilayer":
        return [layer.source() for layer in alg.parameterAsLayerList(parameters, d.name(),
                                                                     context)]
    if kind in ("vector", "source"):
        layer = alg.parameterAsLayer(parameters, d.name(), context)
        return [layer.source()] if layer is not None else [str(parameters.get(d.name()))]
    if kind == "file":
        return [alg.parameterAsFile(parameters, d.name(), context)]
    return []


def input_files(alg, parameters, context):
    """(real path -> parameter name) of every input file and of the
    sidecars beside it, and the set of the input images' folders."""
    files, image_folders = {}, set()
    for d in alg.parameterDefinitions():
        if d.isDestination() or parameters.get(d.name()) in (None, "", []):
            continue
        try:
            sources = _sources(alg, parameters, d, context)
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
            if d.name() in (IMAGES, IMAGE_LIST):
                image_folders.add(os.path.dirname(real))
    return files, image_folders


def check_output_paths(alg, parameters, context, rpc_folders=()):
    """Refuse, before any work, an output that is an input (or its
    sidecar), a file output that is a folder or whose folder is missing or
    read-only, a folder output under a file or (``rpc_folders``: those that
    receive <image id>.vrt and _RPC.TXT files) one of the images' folders,
    and two outputs on one path."""
    inputs, image_folders = input_files(alg, parameters, context)
    seen = {}
    for d, path, folder_output in destination_paths(alg, parameters, context):
        real = os.path.realpath(path)
        label = f"{d.description()} ({d.name()})"
        if real in inputs:
            raise QgsProcessingException(tr(
                "{} would overwrite the input {}: {}. Choose another file.").format(
                    label, inputs[real], path))
        if real in seen:
            raise QgsProcessingException(tr("{} and {} are the same file: {}.").format(
                seen[real], label, path))
        seen[real] = label
        if folder_output:
            if os.path.exists(real) and not os.path.isdir(real):
                raise QgsProcessingException(tr(
                    "{}: {} is a file, not a folder.").format(label, path))
            if d.name() in rpc_folders and real in image_folders:
                raise QgsProcessingException(tr(
                    "{}: {} is the folder of the input images; the refined RPCs would "
                    "replace their RPCs or sidecars. Choose another folder.").format(
                        label, path))
            _check_creatable(real, label, path)
        else:
            if os.path.isdir(real):
                raise QgsProcessingException(tr(
                    "{}: {} is a folder; give a file name.").format(label, path))
            parent = os.path.dirname(real)
            if not os.path.isdir(parent):
                raise QgsProcessingException(tr(
                    "{}: the folder {} does not exist.").format(label, parent))
            _check_writable(parent, label)


def _check_creatable(real, label, path):
    """A folder that exists and can be written, or can be created: its
    nearest existing ancestor is a writable folder."""
    probe = real
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise QgsProcessingException(tr(
            "{}: {} lies under the file {}.").format(label, path, probe))
    _check_writable(probe, label)


def _check_writable(folder, label):
    """Stop the run before any work when ``folder`` does not take a small
    file (a read-only or full disk, a refused permission), naming the
    output and the folder."""
    exc = write_probe_error(folder)
    if exc is not None:
        raise QgsProcessingException(tr(
            "{}: the folder {} cannot be written: {}. Choose another folder.").format(
                label, folder, exc.strerror or exc))


def check_before_run(alg, parameters, context, rpc_folders=()):
    """rpcblock's checks after QGIS's own: an image given (when the
    algorithm reads images), numbers finite, every output path writable and
    none an input."""
    if alg.parameterDefinition(IMAGE_LIST) is not None:
        image_sources(alg, parameters, context)        # some image given
    check_numbers(alg, parameters, context)
    check_output_paths(alg, parameters, context, rpc_folders)
