"""Translation between QGIS layers and the core's arrays and dataclasses."""

import gc
import os
import queue
import struct
import threading

import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsCoordinateTransform, QgsFeature,
                       QgsFeatureRequest, QgsField, QgsFields, QgsGeometry, QgsProcessingException)

from ..core.data.intake import canonical_id
from ..core.data.measurements import Measurements, read_csv_columns
from ..core.errors import CancelledError, RpcBlockError
from ..core.geometry.rpc import PixelConvention, image_id_from_path, to_rpc_pixels
from ..core.geometry.rpcformats import read_rpc
from .compat import FIELD_DOUBLE, FIELD_INT, FIELD_STRING, REQUEST_NO_GEOMETRY

WGS84 = "EPSG:4326"


def read_images(layers, feedback=None, skip_without_rpc=()):
    """RPC models of raster layers or files (paths), keyed by image id (file
    base name), read through GDAL.

    The same file given twice is used once (a warning when ``feedback`` is
    given). Files in ``skip_without_rpc`` (the rasters found in an image
    folder) that have no RPCs are skipped with a warning; any other raster
    without RPCs is an error.

    Raises QgsProcessingException on a raster without RPCs or two different
    files with the same image id.
    """
    models = {}
    twice = []
    skipped = []
    for layer in layers:
        source = layer if isinstance(layer, str) else layer.source()
        image_id = image_id_from_path(source)
        if image_id in models:
            if os.path.realpath(models[image_id].source) == os.path.realpath(source.split("|")[0]):
                twice.append(image_id)
                continue
            raise QgsProcessingException(
                f"Two input rasters have the image id '{image_id}' ({models[image_id].source} and "
                f"{source}); image ids are file base names and must be unique.")
        try:
            models[image_id] = read_rpc(source, image_id)
        except RpcBlockError as exc:
            if source in skip_without_rpc:
                skipped.append(os.path.basename(source))
                continue
            raise QgsProcessingException(str(exc)) from None
    if skipped and feedback is not None:
        feedback.pushWarning(f"{len(skipped)} raster(s) of the image folder without RPCs "
                             f"skipped: {', '.join(skipped[:5])}")
    if not models:
        raise QgsProcessingException("No image given.")
    if twice and feedback is not None:
        feedback.pushWarning(f"Image(s) {', '.join(twice[:5])} given more than once; each file "
                             "is used once.")
    return models


def measurement_layer_in_project(columns=("image_id", "sample", "line")):
    """The id of the current project's vector layer that looks like a table
    of image measurements: it has a field of each name in ``columns`` (in
    any case). The active layer when it is one, else the topmost one in the
    layer tree; None when the project has none, and outside the main thread
    (where the project's layers must not be touched).

    The dialog preselects it: a mandatory layer parameter without a default
    otherwise takes the active layer, often the check points."""
    from qgis.core import QgsProject, QgsVectorLayer
    from qgis.PyQt.QtCore import QCoreApplication, QThread

    app = QCoreApplication.instance()
    if app is None or QThread.currentThread() != app.thread():
        return None
    wanted = {c.lower() for c in columns}

    def holds(layer):
        return isinstance(layer, QgsVectorLayer) and layer.isValid() and \
            wanted <= {n.lower() for n in layer.fields().names()}

    try:
        from qgis.utils import iface
        active = iface.activeLayer() if iface is not None else None
    except ImportError:
        active = None
    if holds(active):
        return active.id()
    for node in QgsProject.instance().layerTreeRoot().findLayers():
        if holds(node.layer()):
            return node.layer().id()
    return None


def preselect_measurement_layer(definition):
    """Have dialogs show the project's measurement table (see
    :func:`measurement_layer_in_project`) in the layer parameter
    ``definition``. Only the dialog's starting value changes: a script that
    leaves the parameter out still gets the error for a missing value."""
    shown = measurement_layer_in_project()
    if shown is not None:
        definition.setGuiDefaultValueOverride(shown)


def find_field(names, field, what, layer="measurements", feedback=None):
    """The name of ``field`` among ``names``, matched without regard to case
    when no exact match exists (with a warning).

    Raises QgsProcessingException naming the layer and the fields it has."""
    if field in names:
        return field
    folded = [n for n in names if n.lower() == str(field).lower()]
    if len(folded) == 1:
        if feedback is not None:
            feedback.pushWarning(f"The {layer} layer has no field '{field}'; '{folded[0]}' (the "
                                 f"same name in another case) is used as the {what}.")
        return folded[0]
    raise QgsProcessingException(
        f"The {layer} layer has no field '{field}' (the {what} field); it has: "
        f"{', '.join(names)}.")


def read_measurements(source, point_field, image_field, sample_field, line_field,
                      convention=PixelConvention.CENTER, feedback=None, allow_duplicates=False):
    """Measurements from a feature source (geometry ignored), or from a CSV
    file given by its path (read directly, as text columns: the way large
    tables come from qgis_process), in the RPC pixel convention.
    ``allow_duplicates`` leaves pairs given twice to the intake policy."""
    if isinstance(source, str):
        pid, iid, s, l = _csv_columns(source, (point_field, image_field, sample_field,
                                               line_field), feedback)
    else:
        pid, iid, s, l = _layer_columns(source, (point_field, image_field, sample_field,
                                                 line_field), feedback)
    rows = np.arange(1, len(pid) + 1)
    try:
        meas = Measurements.from_rows(pid, iid, s, l, rows, source="measurements",
                                      allow_duplicates=allow_duplicates)
    except RpcBlockError as exc:
        raise QgsProcessingException(str(exc)) from None
    rs, rl = to_rpc_pixels(meas.sample, meas.line, convention)
    return Measurements(point_id=meas.point_id, image_id=meas.image_id, sample=rs, line=rl,
                        row=meas.row)


def _four_fields(names, fields, feedback):
    found = [find_field(names, field, label, feedback=feedback) for label, field in
             zip(("point id", "image id", "sample", "line"), fields)]
    if found[2] == found[3]:
        raise QgsProcessingException(
            f"The sample and line fields are the same field, '{found[2]}'; give the column "
            "and the row fields.")
    return found


def _ids(values):
    """id_text of each value, computed once per distinct value."""
    try:
        text = {v: id_text(v) for v in set(values)}
    except TypeError:                     # an unhashable value
        return [id_text(v) for v in values]
    return list(map(text.__getitem__, values))


def _layer_columns(source, fields, feedback):
    """The four columns of a feature source: only those attributes, no
    geometry (the loop runs once per row: 10^6 rows for large blocks)."""
    names = source.fields().names()
    found = _four_fields(names, fields, feedback)
    request = QgsFeatureRequest()
    request.setFlags(REQUEST_NO_GEOMETRY)
    columns = [names.index(f) for f in found]
    request.setSubsetOfAttributes(columns)
    ip, ii, isa, il = columns
    pid, iid, s, l = [], [], [], []
    for k, f in enumerate(source.getFeatures(request)):
        if k % 10000 == 0 and feedback is not None and feedback.isCanceled():
            raise QgsProcessingException("Cancelled while reading the measurements.")
        a = f.attributes()
        pid.append(a[ip])
        iid.append(a[ii])
        s.append(_value(a[isa]))
        l.append(_value(a[il]))
    return _ids(pid), _ids(iid), s, l


def _csv_columns(path, fields, feedback):
    """The four columns of a comma-separated file with a header row (see
    ``read_csv_columns``); empty cells are missing values."""
    try:
        pid, iid, s, l = read_csv_columns(
            path, lambda header: [header.index(n) for n in _four_fields(header, fields, feedback)],
            cancelled=feedback.isCanceled if feedback is not None else None)
    except CancelledError:
        raise QgsProcessingException("Cancelled while reading the measurements.") from None
    except RpcBlockError as exc:
        raise QgsProcessingException(str(exc)) from None
    return _ids(pid), _ids(iid), s, l


def id_text(v):
    """Field value as an id string (integers stay integers: 7.0 and '7.0' ->
    '7')."""
    if v is None:
        return ""
    text = canonical_id(v)
    return "" if text == "NULL" else text


def _value(v):
    """Field value for a numeric column; NULL becomes None (rejected later)."""
    if v is None or str(v) == "NULL":
        return None
    return v


def make_fields(spec):
    """QgsFields from (name, kind) pairs, kind one of 'str', 'float', 'int'."""
    kinds = {"str": FIELD_STRING, "float": FIELD_DOUBLE, "int": FIELD_INT}
    fields = QgsFields()
    for name, kind in spec:
        fields.append(QgsField(name, kinds[kind]))
    return fields


#: Little-endian WKB of a PointZ (type 1001): byte order, type, x, y, z.
_POINT_Z_WKB = struct.Struct("<BIddd").pack


def point_feature(fields, lon, lat, h, attributes, feature=None):
    """A PointZ feature in EPSG:4326 (Z in metres above the WGS84 ellipsoid),
    without geometry where a coordinate is NaN; ``feature`` (with these
    fields) is filled instead of a new one when given."""
    f = QgsFeature(fields) if feature is None else feature
    if lon == lon and lat == lat and h == h:
        # Parsed from WKB, the point is made by QGIS itself: a QgsPoint made
        # in Python is a binding subclass whose every virtual call takes the
        # interpreter lock, which stalls a sink writing from another thread.
        g = QgsGeometry()
        g.fromWkb(_POINT_Z_WKB(1, 1001, lon, lat, h))
        f.setGeometry(g)
    else:
        f.clearGeometry()
    f.setAttributes(attributes)
    return f


def wgs84():
    return QgsCoordinateReferenceSystem(WGS84)


def transform_to_wgs84(crs, context):
    """A transform from ``crs`` to EPSG:4326 in the project's transform context."""
    return QgsCoordinateTransform(crs, wgs84(), context.transformContext())


def file_of(destination):
    """The local file of a sink's destination (its layer options after
    ``|`` left out), None for a memory layer, a database or none."""
    if not destination:
        return None
    path = str(destination).split("|")[0]
    return path if os.path.isabs(path) or os.path.exists(path) else None


#: Bytes written to a folder to see that it takes a file: one block of most
#: file systems, so that a full disk refuses it.
PROBE_BYTES = 4096


#: Free bytes under which a disk on which a sink failed counts as full: a
#: GeoPackage needs about a hundred kilobytes before its first row, and
#: SQLite reports a full disk as the statement that failed next.
FULL_BELOW_BYTES = 1024 * 1024


def free_bytes(folder):
    """Bytes that an unprivileged user may still write on the disk of
    ``folder``."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


def write_probe_error(folder):
    """The OSError of writing, then removing, a small file in ``folder``
    (a read-only or full disk, a refused permission), None when it takes
    it (``os.access`` tells neither a full disk nor, for root, a read-only
    mode)."""
    import tempfile
    try:
        fd, probe = tempfile.mkstemp(prefix=".rpcblock-probe-", dir=folder)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(b"\0" * PROBE_BYTES)
                f.flush()
        finally:
            os.remove(probe)
    except OSError as exc:
        return exc
    return None


def sink_failure(what, path, error):
    """The exception of a sink of ``what`` writing the file ``path`` (None
    for none) that refused features with ``error``: an OSError of a full
    disk for ``path`` when its disk has less than ``FULL_BELOW_BYTES`` free,
    or of a refused write when its folder no longer takes a small file (a
    sink's own error then only tells what its last statement failed on);
    else a Processing error naming the path and the sink's error."""
    if path is None:
        return QgsProcessingException(f"Writing {what} failed: {error}")
    import errno
    folder = os.path.dirname(os.path.abspath(path))
    cause = write_probe_error(folder)
    if cause is not None:
        return OSError(cause.errno, cause.strerror, path)
    if free_bytes(folder) < FULL_BELOW_BYTES:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
    return QgsProcessingException(f"Writing {what} to {path} failed: {error}")


def add_feature(sink, feature, what, destination):
    """Add ``feature`` to ``sink`` (the output of ``what`` at
    ``destination``, the sink's), raising :func:`sink_failure` when the
    sink refuses it: a refused feature otherwise leaves a run that ends
    well with a table short of rows."""
    from qgis.core import QgsFeatureSink
    if not sink.addFeature(feature, QgsFeatureSink.Flag.FastInsert):
        raise sink_failure(what, file_of(destination), sink.lastError())


class BatchWriter:
    """Adds features to one sink in batches from a worker thread, so that
    building the next batch (Python) overlaps writing the last: QGIS's
    bindings release the interpreter lock while a sink writes (OGR encodes
    and stores the rows), which is most of a large table's time.

    Use as a context manager; leaving it waits until the last batch is
    written and the worker has let go of the sink (the caller then drops
    its own reference: a file sink is complete only once every reference
    is gone). With ``close_in_background`` the caller drops its reference
    right after making the writer, leaving waits only for the writing, and
    the file closes in the worker, overlapping what comes next (a
    GeoPackage builds its spatial index on closing); ``wait_closed`` waits
    for it. A batch the sink refuses stops the output with an error naming
    it (``what``) and its file (``destination``, the sink's), raised from
    ``add`` or on leaving (:func:`sink_failure`); an error or
    a cancellation inside the block drops the batches not yet written. Only
    this writer may touch the sink until it is left."""

    def __init__(self, sink, what, fields, size=20_000, close_in_background=False,
                 destination=None):
        from qgis.core import QgsFeatureSink
        self.sink, self.what, self.fields, self.size = sink, what, fields, size
        #: The file written (a sink's destination, without its layer options).
        self.path = file_of(destination)
        self.close_in_background = close_in_background
        self.batch = []
        # Features the sink has written come back to be filled again: a
        # sink copies what it is given, and making a feature is a large
        # share of a row's cost.
        self.written = queue.SimpleQueue()
        self.spare = []
        self.error = None
        self.abort = False
        self.fast = QgsFeatureSink.Flag.FastInsert
        # At most two batches wait for the worker: memory stays bounded by
        # the batch size.
        self.queue = queue.Queue(maxsize=2)
        self.all_written = threading.Event()
        self.thread = threading.Thread(target=self._run, name="rpcblock-writer", daemon=True)
        self.thread.start()

    def _run(self):
        while True:
            batch = self.queue.get()
            if batch is None:
                self.all_written.set()
                self.sink = None              # closes the file when it is the last reference
                return
            if self.error is None and not self.abort and \
                    not self.sink.addFeatures(batch, self.fast):
                self.error = self.sink.lastError() or "the sink refused the features"
            self.written.put(batch)
            batch = None

    def feature(self):
        """A feature with this sink's fields to fill (its attributes and
        geometry set anew) and give to ``add``: a written one when there is
        one, else a new one."""
        if not self.spare:
            try:
                self.spare = self.written.get_nowait()
            except queue.Empty:  # none written yet
                return QgsFeature(self.fields)
        return self.spare.pop()

    def _raise_if_failed(self):
        if self.error is not None:
            raise sink_failure(self.what, self.path, self.error)

    def add(self, feature):
        """Queue one feature; returns True each time a full batch was handed
        to the worker (a point to poll for cancellation)."""
        self.batch.append(feature)
        if len(self.batch) < self.size:
            return False
        self._raise_if_failed()
        self.queue.put(self.batch)
        self.batch = []
        return True

    def __enter__(self):
        # The interpreter's cycle collector would walk every live object
        # again and again while rows are made by the hundred thousand; the
        # rows make no cycles, so it waits until the writer is left.
        self.gc_was_enabled = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.abort = True
        elif self.batch:
            self.queue.put(self.batch)
        self.batch = []
        self.spare = []
        self.queue.put(None)
        if self.close_in_background and exc_type is None and self.error is None:
            self.all_written.wait()
        else:
            # A failed output is removed next: its file must be closed first.
            self.thread.join()
        self.written = None
        if self.gc_was_enabled:
            gc.enable()
        if exc_type is None:
            self._raise_if_failed()
        return False

    def wait_closed(self):
        """Wait until the worker has let go of the sink (and closed its
        file, when it held the last reference)."""
        self.thread.join()
