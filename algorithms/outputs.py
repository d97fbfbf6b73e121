"""The outputs of a run: where they go, their sinks, the refined RPCs'
folder, the post-processors of the layers QGIS loads afterwards, and the
run's transaction, after which a failed run leaves no file and no layer to
load."""

import contextlib
import os
import re

from qgis.core import QgsCoordinateReferenceSystem, QgsProcessingContext

from ..core.products.export import export_refined
from .compat import WKB_NOGEOMETRY
from .corecall import progress_callback, run_core
from .i18n import tr
from .layers import make_fields


def destination_paths(alg, parameters, context):
    """(definition, path, is a folder) of each output given as a local
    file or folder; outputs not asked for, memory layers and databases
    are left out."""
    # In a scratch context: parameterAsOutputLayer announces the layer
    # for loading after the run, and finding a path is no run.
    scratch = QgsProcessingContext()
    scratch.setProject(context.project())
    scratch.setExpressionContext(context.expressionContext())
    for d in alg.destinationParameterDefinitions():
        value = parameters.get(d.name())
        if value in (None, ""):
            continue
        folder_output = d.type() == "folderDestination"
        if folder_output:
            path = alg.parameterAsString(parameters, d.name(), scratch)
        elif d.type() == "fileDestination":
            path = alg.parameterAsFileOutput(parameters, d.name(), scratch)
        else:
            path = alg.parameterAsOutputLayer(parameters, d.name(), scratch)
        path = str(path or "").split("|")[0]
        if not path or path.startswith(("memory:", "TEMPORARY_OUTPUT")) or \
                "://" in path or path.startswith(("postgres", "dbname")):
            continue
        yield d, path, folder_output


def output_sink(alg, parameters, name, context, fields, geometry_type, crs):
    """parameterAsSink, with integers written as integers in CSV files
    (GDAL's CSV driver quotes a number of an integer field by default, and
    QGIS then reads the column as text), and a loaded layer named by the
    output's label where a model named it by an output id."""
    options = []
    dest = parameters.get(name)
    target = getattr(dest, "sink", None)
    target = target.staticValue() if target is not None else dest
    if str(target or "").lower().endswith(".csv"):
        options = ["STRING_QUOTING=IF_NEEDED"]
    sink, where = alg.parameterAsSink(parameters, name, context, fields, geometry_type, crs,
                                      layerOptions=options)
    if where and context.willLoadLayerOnCompletion(where):
        # A model names its outputs' layers by the output's name, which
        # the shipped models keep as ids for scripts (ADJUSTED_POINTS);
        # the layers panel then showed those ids.
        details = context.layerToLoadOnCompletionDetails(where)
        if re.fullmatch(r"[A-Z][A-Z0-9_]*", details.name or ""):
            details.name = alg.parameterDefinition(name).description()
    return sink, where


def table_sink(alg, parameters, key, context, spec):
    """The optional table output ``key`` (no geometry) with the fields of
    ``spec``: (fields, sink, destination), all None when not asked for."""
    if parameters.get(key) is None:
        return None, None, None
    fields = make_fields(spec)
    sink, dest = output_sink(alg, parameters, key, context, fields, WKB_NOGEOMETRY,
                             QgsCoordinateReferenceSystem())
    return fields, sink, dest


def write_refined(models, params, folder, feedback):
    """The refined RPCs of the images ``models`` (image id -> RpcModel) with
    the bias corrections ``params`` (image id -> e0..f2, pixels and pixels
    per pixel) folded in, as <image id>.vrt and _RPC.TXT files in
    ``folder``, each reported in the log; returns (number written, worst
    fit error in pixels)."""
    sources = {i: m.source for i, m in models.items()}
    out = run_core(export_refined, models, params, folder, sources,
                   progress=progress_callback(feedback))
    worst = 0.0
    for image_id, (ref, vrt, _) in sorted(out.items()):
        worst = max(worst, ref.max_error)
        feedback.pushInfo(tr("{}: refined RPC by {} (fit error {:.2e} px max) -> {}").format(
            image_id, ref.method, ref.max_error, vrt))
    return len(out), worst


def set_post_processor(context, destination, processor):
    """Have ``processor`` (a QgsProcessingLayerPostProcessorInterface) run on
    the layer of ``destination`` when QGIS loads it after the run.

    The context takes the C++ object but not its Python half, which goes
    with its last Python reference; QGIS would then call a post-processor
    without our code (it does nothing). QGIS calls it after the run, through
    the context of the run (that of a dialog, of processing.run, or a
    model's, which its child algorithms share), so the context keeps it."""
    context.layerToLoadOnCompletionDetails(destination).setPostProcessor(processor)
    kept = getattr(context, "_rpcblock_post_processors", None)
    if kept is None:
        kept = context._rpcblock_post_processors = []
    kept.append(processor)


class OutputTransaction:
    """A run's outputs, all or nothing: ``with OutputTransaction(alg,
    parameters, context): ...`` around the run.

    Opened, it notes the file outputs (not folders) as they are and the
    layers already announced for loading. When the run fails, nothing
    half-written stays: the layers the run's sinks announced are withdrawn
    (QGIS's dialog would try to load them, and below the error list them as
    "not correctly generated"), and the file outputs it created or changed
    are removed, with a GeoPackage's journal files. (Folder outputs are
    written in a scratch folder and moved in whole, see core.products.export.)"""

    def __init__(self, alg, parameters, context):
        self.context = context
        self.announced = set(context.layersToLoadOnCompletion())
        #: {real path: (inode, mtime, size), or None when missing}
        self.files = {}
        for _d, path, folder in destination_paths(alg, parameters, context):
            if not folder:
                real = os.path.realpath(path)
                self.files[real] = _file_state(real)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.remove_files()
            self.withdraw_layers()
        return False

    def withdraw_layers(self):
        """Announce only the layers announced before the run."""
        self.context.setLayersToLoadOnCompletion(
            {k: v for k, v in self.context.layersToLoadOnCompletion().items()
             if k in self.announced})

    def remove_files(self):
        """Remove the file outputs the run created or changed."""
        for real, before in self.files.items():
            now = _file_state(real)
            if now is not None and now != before:
                for name in (real, real + "-wal", real + "-shm", real + "-journal"):
                    with contextlib.suppress(OSError):
                        os.remove(name)


def _file_state(path):
    """(inode, mtime in ns, size) of a file, None when it is missing."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size
