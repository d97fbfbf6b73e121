"""The outputs of a run: where they go, their sinks, the refined RPCs'
folder, the post-processors of the layers QGIS loads afterwards, and the
run's transaction, after which a failed run leaves no file and no layer to
load."""

import contextlib
import os
import re

from qgis.core import QgsCoordinateReferenceSystem, QgsProcessingContext, QgsProcessingException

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

    Opened, it notes every file output as it is, every folder output with
    what it holds, and the layers already announced for loading. When the
    run fails, nothing half-written stays: the layers the run's sinks
    announced are withdrawn (QGIS's dialog would try to load them, and below
    the error list them as "not correctly generated"); the file outputs it
    created or changed are removed, with a GeoPackage's journal files; in a
    folder output, the files it created or changed are removed, and the
    folders it created (the output folder itself included)."""

    def __init__(self, alg, parameters, context):
        self.context = context
        self.announced = set(context.layersToLoadOnCompletion())
        #: {real path: (inode, mtime, size), or None when missing}
        self.files = {}
        #: {real path of a folder output: {path inside: state} or None when missing}
        self.folders = {}
        for _d, path, folder in destination_paths(alg, parameters, context):
            real = os.path.realpath(path)
            if folder:
                self.folders[real] = _folder_state(real)
            else:
                self.files[real] = _file_state(real)

    @property
    def paths(self):
        """Every output file and folder of the run (real paths)."""
        return sorted(self.files) + sorted(self.folders)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            # The failed run's frames hold its sinks, whose files stay open
            # (a full disk's space with them) while they live: let go first.
            import traceback
            traceback.clear_frames(tb)
            self.remove_files()
            self.remove_folder_contents()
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

    def remove_folder_contents(self):
        """In every folder output, remove what the run created or changed;
        then the folders it created, deepest first, when left empty."""
        for real, before in self.folders.items():
            now = _folder_state(real)
            if now is None:
                continue
            before = before or {}
            for path, state in now.items():
                if state != "dir" and before.get(path) != state:
                    with contextlib.suppress(OSError):
                        os.remove(path)
            made = [p for p, state in now.items() if state == "dir" and p not in before]
            for path in sorted(made, key=len, reverse=True):
                with contextlib.suppress(OSError):
                    os.rmdir(path)


def _file_state(path):
    """(inode, mtime in ns, size) of a file, None when it is missing."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def _folder_state(folder):
    """{path: file state, or "dir"} of everything under ``folder``, the
    folder itself included as "dir"; None when it is not a folder."""
    if not os.path.isdir(folder):
        return None
    out = {folder: "dir"}
    for base, dirs, files in os.walk(folder):
        for name in dirs:
            out[os.path.join(base, name)] = "dir"
        for name in files:
            path = os.path.join(base, name)
            out[path] = _file_state(path)
    return out


def os_error(exc, outputs):
    """The Processing error of an OSError ``exc`` raised in a run whose
    outputs are ``outputs`` (real paths): one sentence that names the file
    (when the OS did not say which, the outputs) and the cause, with the
    remedy for a full disk, a read-only disk and a refused permission."""
    import errno
    full = tr("free some space or choose another place for the outputs")
    denied = tr("choose a folder you may write to")
    remedy = {errno.ENOSPC: full, errno.EDQUOT: full, errno.EFBIG: full,
              errno.EACCES: denied, errno.EPERM: denied,
              errno.EROFS: tr("choose a folder on a writable disk")}.get(exc.errno)
    name = exc.filename
    writing = remedy is not None or name is None or any(
        os.path.realpath(name) == p or os.path.realpath(name).startswith(p + os.sep)
        for p in outputs)
    reason = exc.strerror or str(exc)
    if not writing:
        return QgsProcessingException(tr("Cannot read {}: {}.").format(name, reason))
    return QgsProcessingException(tr(
        "Cannot write {}: {}; {}. Nothing of this run's outputs was kept.").format(
            name or ", ".join(outputs) or tr("the outputs"), reason,
            remedy or tr("check the path")))
