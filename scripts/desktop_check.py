"""Run inside the QGIS desktop (``scripts/desktop_check.sh`` starts it under
Xvfb): open every rpcblock algorithm's dialog as a user would, validate the
shipped models as the designer does, and save screenshots of the dialogs.

Writes ``<out>/report.json`` (per dialog: size, horizontal scroll bar shown,
help URL; per model: validation errors) and ``<out>/<algorithm>.png``; then
quits QGIS. ``<out>`` comes from the environment variable RPCBLOCK_DESKTOP_OUT.
"""

import json
import os
import traceback

from qgis.core import QgsApplication
from qgis.PyQt.QtCore import QTimer
from qgis.PyQt.QtWidgets import QScrollArea
from qgis.utils import iface

OUT = os.environ.get("RPCBLOCK_DESKTOP_OUT", "/tmp/rpcblock-desktop")


def _check():
    import processing

    os.makedirs(OUT, exist_ok=True)
    report = {"dialogs": {}, "models": {}}
    registry = QgsApplication.processingRegistry()
    provider = registry.providerById("rpcblock")
    report["provider_loaded"] = provider is not None
    for alg in sorted(provider.algorithms() if provider else [], key=lambda a: a.id()):
        entry = {}
        try:
            dialog = processing.createAlgorithmDialog(alg.id(), {})
            dialog.show()
            QgsApplication.processEvents()
            areas = dialog.findChildren(QScrollArea)
            entry["size"] = [dialog.width(), dialog.height()]
            entry["horizontal_scrollbar"] = any(a.horizontalScrollBar().isVisible()
                                                for a in areas)
            entry["help_url"] = alg.helpUrl()
            # The widgets that ask for more width than the panel has: what
            # makes the horizontal scroll bar.
            from qgis.PyQt.QtWidgets import QWidget
            wide = []
            for area in areas:
                room = area.viewport().width()
                for w in area.widget().findChildren(QWidget) if area.widget() else []:
                    need = max(w.minimumSizeHint().width(), w.minimumWidth())
                    if need > room and w.isVisible():
                        wide.append(f"{type(w).__name__} {w.objectName()} "
                                    f"{getattr(w, 'text', lambda: '')()!s:.60} {need}>{room}")
            entry["too_wide"] = wide[:8]
            dialog.grab().save(os.path.join(OUT, alg.name() + ".png"))
            dialog.close()
        except Exception:  # noqa: BLE001 (reported, the check goes on)
            entry["error"] = traceback.format_exc()
        report["dialogs"][alg.id()] = entry
        if alg.id().endswith("workflow"):
            model = alg.create()
            ok, errors = model.validate()
            report["models"][alg.id()] = {"valid": bool(ok), "errors": list(errors),
                                          "id_after_create": model.id()}
    points = os.environ.get("RPCBLOCK_DESKTOP_POINTS")
    if points:
        QTimer.singleShot(0, lambda: _styled(points, report))
    else:
        _finish(report)


def _styled(points, report):
    """The adjusted points of a run, with the style rpcblock gives them, on
    the map canvas (the legend in its own picture)."""
    import numpy as np
    from qgis.core import QgsProject, QgsVectorLayer
    from rpcblock.algorithms.styles import points_renderer
    from rpcblock.core.report import block_arrow_exaggeration

    layer = QgsVectorLayer(points, "Adjusted points", "ogr")
    placed = [f for f in layer.getFeatures() if not f.geometry().isNull()]
    feats = [f for f in placed if f["role"] == "check"]
    e = block_arrow_exaggeration(np.array([f.geometry().constGet().x() for f in placed]),
                                 np.array([f.geometry().constGet().y() for f in placed]),
                                 np.array([f["dx_m"] for f in feats]),
                                 np.array([f["dy_m"] for f in feats]))
    layer.setRenderer(points_renderer(e))
    QgsProject.instance().addMapLayer(layer)
    canvas = iface.mapCanvas()
    canvas.setExtent(layer.extent().buffered(0.1 * layer.extent().width()))
    canvas.refresh()
    report["styled"] = {"exaggeration": e, "check_points": len(feats)}

    def grab():
        iface.mainWindow().grab().save(os.path.join(OUT, "styled_result.png"))
        _finish(report)
    QTimer.singleShot(4000, grab)


def _finish(report):
    with open(os.path.join(OUT, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    iface.actionExit().trigger()


QTimer.singleShot(3000, _check)
