"""algorithms.layers.BatchWriter: features reach the sink complete and in
order from its worker thread, also when the features it recycles are
filled again (a memory layer and a GeoPackage); a refused batch and a
failure inside the block end the output with an error, without hanging."""

import threading

import pytest
from qgis.core import (QgsCoordinateReferenceSystem, QgsCoordinateTransformContext,
                       QgsFeature, QgsFields, QgsProcessingException, QgsVectorFileWriter,
                       QgsVectorLayer, QgsWkbTypes)

from rpcblock.algorithms.layers import BatchWriter


class Sink:
    """A sink that records its batches (and the thread that wrote them),
    and refuses the batch numbered ``refuse``."""

    def __init__(self, refuse=None):
        self.batches, self.threads, self.refuse = [], set(), refuse

    def addFeatures(self, batch, flags):  # noqa: N802 (QGIS API)
        self.threads.add(threading.current_thread().name)
        if len(self.batches) == self.refuse:
            return False
        self.batches.append([f.attributes()[0] for f in batch])
        return True

    def lastError(self):  # noqa: N802 (QGIS API)
        return "no space left on the device"


def _feature(k):
    f = QgsFeature()
    f.setAttributes([k])
    return f


def test_every_feature_arrives_in_order_from_the_worker():
    sink = Sink()
    polls = 0
    with BatchWriter(sink, "the residuals", QgsFields(), size=4) as w:
        for k in range(10):
            polls += w.add(_feature(k))
    assert polls == 2                                     # two full batches handed over
    assert sink.batches == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert sink.threads == {"rpcblock-writer"}
    assert w.sink is None                                 # released with the caller's


def test_a_refused_batch_stops_the_output_naming_it():
    sink = Sink(refuse=1)
    with pytest.raises(QgsProcessingException,
                       match="Writing the residuals failed: no space left on the device"):
        with BatchWriter(sink, "the residuals", QgsFields(), size=2) as w:
            for k in range(9):
                w.add(_feature(k))
    assert sink.batches == [[0, 1]]                       # nothing after the refused batch


def test_a_failure_inside_drops_the_rest_and_ends_the_worker():
    sink = Sink()
    with pytest.raises(RuntimeError, match="cancelled"):
        with BatchWriter(sink, "the points", QgsFields(), size=2) as w:
            for k in range(5):
                w.add(_feature(k))
            raise RuntimeError("cancelled")
    assert not w.thread.is_alive()
    assert sum(len(b) for b in sink.batches) <= 4         # the last, partial batch is dropped


@pytest.mark.parametrize("kind", ["memory", "gpkg"])
def test_recycled_features_do_not_change_what_was_written(tmp_path, kind):
    """Every feature comes from ``feature()``, so after the first batches
    they are written ones filled again: each row must still hold its own
    values (a sink that kept a reference would show the last ones)."""
    layer = QgsVectorLayer("None?field=k:integer&field=name:string", "t", "memory")
    fields = layer.fields()
    if kind == "memory":
        sink, writer = layer.dataProvider(), None
    else:
        path = str(tmp_path / "t.gpkg")
        opts = QgsVectorFileWriter.SaveVectorOptions()
        opts.driverName = "GPKG"
        writer = sink = QgsVectorFileWriter.create(path, fields, QgsWkbTypes.Type.NoGeometry,
                                                   QgsCoordinateReferenceSystem(),
                                                   QgsCoordinateTransformContext(), opts)
    seen = set()
    with BatchWriter(sink, "the table", fields, size=7) as w:
        for k in range(100):
            f = w.feature()
            seen.add(id(f))
            f.setAttributes([k, f"row {k}"])
            w.add(f)
    assert len(seen) < 100                                # features were recycled
    if kind == "gpkg":
        del sink, writer, w
        layer = QgsVectorLayer(path, "t", "ogr")
    rows = sorted((f["k"], f["name"]) for f in layer.getFeatures())
    assert rows == [(k, f"row {k}") for k in range(100)]



def test_points_keep_their_coordinates_and_a_nan_point_has_no_geometry(tmp_path):
    """point_feature's geometry (made from WKB) round trip through a
    GeoPackage: degrees and metres bit for bit, numpy scalars included."""
    import numpy as np

    from rpcblock.algorithms.layers import make_fields, point_feature

    fields = make_fields((("point_id", "str"),))
    path = str(tmp_path / "p.gpkg")
    opts = QgsVectorFileWriter.SaveVectorOptions()
    opts.driverName = "GPKG"
    sink = QgsVectorFileWriter.create(path, fields, QgsWkbTypes.Type.PointZ,
                                      QgsCoordinateReferenceSystem("EPSG:4326"),
                                      QgsCoordinateTransformContext(), opts)
    coords = {"a": (96.123456789012, -33.5, 1234.5678),
              "b": (np.float64(-179.99999999), np.float64(89.25), np.float32(-12.5)),
              "c": (10, 20, 30), "d": (1.0, float("nan"), 5.0)}
    with BatchWriter(sink, "the points", fields, size=3) as w:
        for pid, (lon, lat, h) in coords.items():
            w.add(point_feature(fields, lon, lat, h, [pid], w.feature()))
    del sink, w
    got = {}
    for f in QgsVectorLayer(path, "p", "ogr").getFeatures():
        g = f.geometry()
        # QGIS 3.22 stores a feature without geometry as POINT EMPTY.
        got[f["point_id"]] = None if g.isNull() or g.isEmpty() else (
            g.constGet().x(), g.constGet().y(), g.constGet().z())
    assert got == {"a": coords["a"], "b": tuple(float(v) for v in coords["b"]),
                   "c": (10.0, 20.0, 30.0), "d": None}


def test_the_cycle_collector_pauses_inside_and_comes_back_as_it_was():
    import gc
    assert gc.isenabled()
    with BatchWriter(Sink(), "the residuals", QgsFields()):
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with BatchWriter(Sink(), "the residuals", QgsFields()):
            pass
        assert not gc.isenabled()                         # left off, as it was
    finally:
        gc.enable()


class ClosingSink(Sink):
    """A Sink that records the thread it is closed (destroyed) in."""

    closed_in = []

    def __del__(self):
        ClosingSink.closed_in.append(threading.current_thread().name)


def test_a_sink_let_go_of_closes_in_the_worker_after_the_writing():
    ClosingSink.closed_in = []
    sink = ClosingSink()
    batches = sink.batches
    w = BatchWriter(sink, "the adjusted points", QgsFields(), size=3,
                    close_in_background=True)
    del sink
    with w:
        for k in range(7):
            w.add(_feature(k))
    assert batches == [[0, 1, 2], [3, 4, 5], [6]]         # all written on leaving
    w.wait_closed()
    assert ClosingSink.closed_in == ["rpcblock-writer"]


def test_without_background_closing_the_caller_closes_the_sink():
    ClosingSink.closed_in = []
    sink = ClosingSink()
    with BatchWriter(sink, "the residuals", QgsFields(), size=3) as w:
        w.add(_feature(0))
    assert w.sink is None and not w.thread.is_alive()     # the worker let go on leaving
    del sink
    assert ClosingSink.closed_in == [threading.current_thread().name]


def test_a_refused_batch_is_reported_on_leaving_with_background_closing():
    sink = Sink(refuse=0)
    w = BatchWriter(sink, "the adjusted points", QgsFields(), size=10,
                    close_in_background=True)
    with pytest.raises(QgsProcessingException, match="Writing the adjusted points failed"):
        with w:
            w.add(_feature(0))
    w.wait_closed()
