"""Run inside the QGIS desktop (``scripts/desktop_check.sh`` starts it under
Xvfb): open every rpcblock algorithm's dialog as a user would, validate the
shipped models as the designer does, and save screenshots of the dialogs.

Writes ``<out>/report.json`` (per dialog: size, horizontal scroll bar shown,
help URL; per model: validation errors) and ``<out>/<algorithm>.png``; then
quits QGIS. ``<out>`` comes from the environment variable RPCBLOCK_DESKTOP_OUT.
With RPCBLOCK_DESKTOP_BLOCK (a folder simulateblock wrote), the shipped model is
also run from its dialog, as a user clicks Run, and the report says whether the
desktop kept answering meanwhile (the longest pause of a 50 ms timer).
"""

import glob
import json
import os
import traceback

from qgis.core import QgsApplication
from qgis.PyQt.QtCore import QTimer
from qgis.PyQt.QtWidgets import QScrollArea
from qgis.utils import iface

OUT = os.environ.get("RPCBLOCK_DESKTOP_OUT", "/tmp/rpcblock-desktop")


def _shown_dialog(alg_id, params):
    """The algorithm's dialog with ``params``, shown as the toolbox shows it
    and laid out."""
    import processing

    dialog = processing.createAlgorithmDialog(alg_id, params)
    dialog.show()
    QgsApplication.processEvents()
    return dialog


def _check():
    os.makedirs(OUT, exist_ok=True)
    report = {"dialogs": {}, "models": {}}
    registry = QgsApplication.processingRegistry()
    provider = registry.providerById("rpcblock")
    report["provider_loaded"] = provider is not None
    for alg in sorted(provider.algorithms() if provider else [], key=lambda a: a.id()):
        entry = {}
        try:
            dialog = _shown_dialog(alg.id(), {})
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
            from qgis.PyQt.QtWidgets import QLabel
            entry["optional_labels"] = sorted(
                lab.text() for lab in dialog.findChildren(QLabel)
                if "[optional]" in lab.text() and lab.isVisible())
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
    block = os.environ.get("RPCBLOCK_DESKTOP_BLOCK")
    if block:
        _preselection(block, report)
        QTimer.singleShot(0, lambda: _run_model(block, report, lambda r: _run_failing(
            block, r, _after_model)))
    else:
        _after_model(report)


def _block_inputs(block):
    """The images, GCPs, check points and DEM of a block folder simulateblock
    wrote, as geoposition's (and the model's) parameters."""
    return {"IMAGES": sorted(glob.glob(os.path.join(block, "images", "*.vrt"))),
            "GCPS": os.path.join(block, "gcps.gpkg"),
            "CHECKPOINTS": os.path.join(block, "checkpoints.gpkg"),
            "DEM": os.path.join(block, "dems", "srtm_like.tif")}


def _preselection(block, report):
    """What the dialogs first show for the measurement table in a project
    holding the block's measurements (a delimited-text layer), GCPs and
    check points, with the check points active: per case, the layer each
    dialog selects and the columns its field boxes show. Without a
    measurement-like layer QGIS's own rule (the active layer) is left."""
    from qgis.core import QgsProject, QgsVectorLayer

    project = QgsProject.instance()
    entry = report["preselection"] = {}
    try:
        uri = ("file://" + os.path.abspath(os.path.join(block, "measurements.csv"))
               + "?type=csv&detectTypes=yes&geomType=none")
        table = QgsVectorLayer(uri, "measurements", "delimitedtext")
        points = [QgsVectorLayer(os.path.join(block, f + ".gpkg"), f, "ogr")
                  for f in ("gcps", "checkpoints")]
        for layer in [table] + points:
            if not layer.isValid():
                raise RuntimeError(f"cannot open {layer.source()}")
            project.addMapLayer(layer)
        iface.setActiveLayer(points[1])
        for case in ("with_table", "without_table"):
            if case == "without_table":
                project.removeMapLayer(table.id())
            seen = entry[case] = {}
            for alg_id in ("rpcblock:geoposition", "rpcblock:rpcblock_workflow"):
                dialog = _shown_dialog(alg_id, {})
                wrappers = dialog.mainWidget().wrappers
                chosen = project.mapLayer(str(wrappers["MEASUREMENTS"].widgetValue()))
                seen[alg_id] = {"layer": chosen.name() if chosen else None}
                if "IMAGE_ID_FIELD" in wrappers:
                    seen[alg_id]["fields"] = [
                        str(wrappers[k].widgetValue()) for k in
                        ("POINT_ID_FIELD", "IMAGE_ID_FIELD", "SAMPLE_FIELD", "LINE_FIELD")]
                if case == "with_table" and alg_id.endswith("geoposition"):
                    dialog.grab().save(os.path.join(OUT, "geoposition_in_a_project.png"))
                dialog.close()
        for layer in points:
            project.removeMapLayer(layer.id())
    except Exception:  # noqa: BLE001 (reported, the check goes on)
        entry["error"] = traceback.format_exc()


def _run_failing(block, report, then, untick=True):
    """geoposition from its dialog with a report asked for and a
    measurement table that names no image of the block: the run fails
    inside the algorithm, and the report says what the dialog's log then
    shows. QGIS adds "HTML output has been generated" for algorithms whose
    hasHtmlOutputs() is true, when it has no layers to load (with layers it
    says which were "not correctly generated" and stops there): first with
    the output layers' "Open output file" boxes unticked, as a user does who
    writes files, then (``failed_run_loading``) with them ticked."""
    import tempfile
    import time

    from qgis.PyQt.QtWidgets import QCheckBox, QTextEdit

    if untick:
        def next_step(r):
            QTimer.singleShot(0, lambda: _run_failing(block, r, then, untick=False))
    else:
        next_step = then

    work = tempfile.mkdtemp(prefix="rpcblock-failing-")
    with open(os.path.join(block, "measurements.csv")) as f:
        rows = f.read().splitlines()
    col = rows[0].split(",").index("image_id")
    table = os.path.join(work, "elsewhere.csv")
    with open(table, "w") as f:
        f.write("\n".join([rows[0]] + [",".join("IMG_NOT_IN_BLOCK" if k == col else v
                                                 for k, v in enumerate(r.split(",")))
                                        for r in rows[1:]]) + "\n")
    params = dict(_block_inputs(block), MEASUREMENTS=table, **{
              "OUTPUT_POINTS": os.path.join(work, "points.gpkg"),
              "OUTPUT_IMAGES": os.path.join(work, "images.csv"),
              "OUTPUT_RESIDUALS": os.path.join(work, "residuals.csv"),
              "OUTPUT_REPORT": os.path.join(work, "report.html")})
    entry = report["failed_run" if untick else "failed_run_loading"] = {}
    try:
        dialog = _shown_dialog("rpcblock:geoposition", params)
        boxes = [b for b in dialog.findChildren(QCheckBox) if b.text().startswith("Open output")]
        for b in boxes:
            b.setChecked(not untick)
        entry["boxes_unticked" if untick else "boxes_ticked"] = len(boxes)
    except Exception:  # noqa: BLE001 (reported, the check goes on)
        entry["error"] = traceback.format_exc()
        next_step(report)
        return
    setattr(_run_failing, "dialog" if untick else "dialog_loading", dialog)
    started = time.monotonic()

    def log():
        return "\n".join(w.toPlainText() for w in dialog.findChildren(QTextEdit))

    def poll():
        text = log()
        if "Execution failed" not in text and time.monotonic() - started < 60:
            QTimer.singleShot(200, poll)
            return
        # What QGIS prints after the run comes right after that line.
        QTimer.singleShot(1000, collect)

    def collect():
        text = log()
        entry.update(failed="Execution failed" in text,
                     html_message="HTML output has been generated" in text,
                     not_generated_message="not correctly generated" in text,
                     names_the_image="IMG_NOT_IN_BLOCK" in text,
                     files_left=sorted(os.listdir(work)))
        dialog.grab().save(os.path.join(OUT, "failed_run.png" if untick
                                        else "failed_run_loading.png"))
        dialog.close()
        next_step(report)
    QTimer.singleShot(200, poll)
    dialog.runAlgorithm()


def _after_model(report):
    points = os.environ.get("RPCBLOCK_DESKTOP_POINTS")
    real = os.environ.get("RPCBLOCK_DESKTOP_REAL")
    if real:
        QTimer.singleShot(0, lambda: _run_real(real, report, _after_real))
    else:
        _after_real(report)


def _after_real(report):
    points = os.environ.get("RPCBLOCK_DESKTOP_POINTS")
    if points:
        QTimer.singleShot(0, lambda: _styled(points, report))
    else:
        _plugin_manager(report, _finish)


def _run_real(shareloc, report, then):
    """The matched-tie-point model on a real pair, as a user runs it: the
    Ventoux Pleiades crops and their SRTM tile (``shareloc``: the folder
    of ../shared/data/shareloc) loaded as layers, no GCP, the run started
    from the model's dialog. The layers are made from copies in OUT: a
    layer in the desktop computes its raster's statistics, which GDAL keeps
    in a .aux.xml beside the file, and the shared data stay as they are.
    The report gets the run's outcome, the loaded layers' names and the
    legend of the adjusted points; the map goes to real_run.png."""
    import shutil
    import time

    from qgis.core import QgsProject, QgsRasterLayer

    out = os.path.join(OUT, "real_run")
    data = os.path.join(OUT, "real_inputs")
    os.makedirs(out, exist_ok=True)
    os.makedirs(data, exist_ok=True)
    project = QgsProject.instance()
    entry = report["real_run"] = {}
    try:
        for name in ("left_image.tif", "left_image.geom", "right_image.tif", "right_image.geom"):
            shutil.copy(os.path.join(shareloc, "phr_ventoux_2013", name), data)
        shutil.copy(os.path.join(shareloc, "dem_srtm_N44E005", "N44E005.hgt"), data)
        images = [QgsRasterLayer(os.path.join(data, n + ".tif"), n)
                  for n in ("left_image", "right_image")]
        dem = QgsRasterLayer(os.path.join(data, "N44E005.hgt"), "srtm")
        for layer in images + [dem]:
            if not layer.isValid():
                raise RuntimeError(f"cannot open {layer.source()}")
            project.addMapLayer(layer)
        params = {"IMAGES": [l.id() for l in images], "DEM": dem.id(), "RESOLUTION": 2,
                  "matchtiepoints:MATCHED_TIE_POINTS": os.path.join(out, "tie.gpkg"),
                  "geoposition:ADJUSTED_POINTS": os.path.join(out, "points.gpkg"),
                  "geoposition:IMAGE_PARAMETERS": os.path.join(out, "images.csv"),
                  "geoposition:RESIDUALS": os.path.join(out, "residuals.csv"),
                  "geoposition:REPORT": os.path.join(out, "report.html"),
                  "exportrpc:REFINED_RPC_FOLDER": os.path.join(out, "rpc"),
                  "orthorectify:ORTHOIMAGE_FOLDER": os.path.join(out, "ortho")}
        before = set(project.mapLayers())
        dialog = _shown_dialog("rpcblock:rpcblock_matched_workflow", params)
    except Exception:  # noqa: BLE001 (reported, the check goes on)
        entry["error"] = traceback.format_exc()
        then(report)
        return
    started = time.monotonic()

    def done(ok, results):
        try:
            entry.update(ok=bool(ok), seconds=round(time.monotonic() - started, 2))
            new = [project.mapLayer(i) for i in set(project.mapLayers()) - before]
            entry["layer_names"] = sorted(l.name() for l in new)
            points = next((l for l in new if l.name() == "Adjusted points"), None)
            if points is not None:
                entry["legend"] = [c.label() for c in points.renderer().categories()]
                entry["tie_points"] = sum(1 for f in points.getFeatures() if f["role"] == "tie")
                canvas = iface.mapCanvas()
                canvas.setExtent(points.extent().buffered(0.2 * points.extent().width()))
                canvas.refresh()
        except Exception:  # noqa: BLE001 (reported, the check goes on)
            entry["error"] = traceback.format_exc()
        dialog.close()

        def grab():
            iface.mainWindow().grab().save(os.path.join(OUT, "real_run.png"))
            for layer_id in set(project.mapLayers()) - before:
                project.removeMapLayer(layer_id)
            for layer in images + [dem]:
                project.removeMapLayer(layer.id())
            then(report)
        QTimer.singleShot(3000, grab)
    dialog.algorithmFinished.connect(done)
    _run_real.dialog = dialog
    dialog.runAlgorithm()


def _plugin_manager(report, then):
    """The plugin manager's page of rpcblock, as a user opens it: the links
    it shows (the metadata's homepage, tracker, repository and email become
    links there; the tags and the installed folder always do)."""
    from qgis.PyQt import sip
    from qgis.PyQt.QtWidgets import QApplication, QListView, QWidget

    entry = report["plugin_manager"] = {}

    def read():
        try:
            window = next(w for w in QApplication.topLevelWidgets()
                          if w.isVisible() and w.windowTitle().startswith("Plugins"))
            view = next(v for v in window.findChildren(QListView) if v.objectName() == "vwPlugins")
            model = view.model()
            for row in range(model.rowCount()):
                if model.index(row, 0).data() == "RPC Block Adjustment":
                    view.setCurrentIndex(model.index(row, 0))
            QTimer.singleShot(1500, lambda: collect(window))
        except Exception:  # noqa: BLE001 (reported, the check goes on)
            entry["error"] = traceback.format_exc()
            then(report)

    def collect(window):
        import re
        try:
            details = next(c for c in window.findChildren(QWidget)
                           if c.objectName() == "wvDetails")
            try:
                from qgis.PyQt.QtWebKitWidgets import QWebView
                html = sip.cast(details, QWebView).page().mainFrame().toHtml()
            except ImportError:
                from qgis.PyQt.QtWidgets import QTextBrowser
                html = sip.cast(details, QTextBrowser).toHtml()
            entry["shows_plugin"] = "RPC Block Adjustment" in html
            entry["links"] = re.findall(r'href="([^"]*)"', html)
            window.grab().save(os.path.join(OUT, "plugin_manager.png"))
            window.close()
        except Exception:  # noqa: BLE001 (reported, the check goes on)
            entry["error"] = traceback.format_exc()
        then(report)
    # The manager may be modal (trigger() returns when it closes): the
    # reading is scheduled first.
    QTimer.singleShot(3000, read)
    iface.actionManagePlugins().trigger()


def _run_model(block, report, then):
    """geoposition -> exportrpc -> orthorectify from the model's dialog on a
    simulated block, the run started as the Run button starts it. A timer
    ticking every 50 ms on the desktop's event loop measures how long the
    desktop stopped answering during the run."""
    import time

    from qgis.core import QgsProject

    out = os.path.join(OUT, "model_run")
    os.makedirs(out, exist_ok=True)
    params = dict(_block_inputs(block), **{
        "MEASUREMENTS": os.path.join(block, "measurements.csv"), "DEM_VERTICAL": 0,
        "DEM_SIGMA": 4.5, "METHOD": 1, "RESOLUTION": 40,
        "geoposition:ADJUSTED_POINTS": os.path.join(out, "points.gpkg"),
        "geoposition:IMAGE_PARAMETERS": os.path.join(out, "images.csv"),
        "geoposition:RESIDUALS": os.path.join(out, "residuals.csv"),
        "geoposition:REPORT": os.path.join(out, "report.html"),
        "exportrpc:REFINED_RPC_FOLDER": os.path.join(out, "rpc"),
        "orthorectify:ORTHOIMAGE_FOLDER": os.path.join(out, "ortho")})
    entry = report["model_run"] = {"layers_before": len(QgsProject.instance().mapLayers())}
    ticks = {"last": time.monotonic(), "max_gap_s": 0.0}

    def tick():
        now = time.monotonic()
        ticks["max_gap_s"] = max(ticks["max_gap_s"], now - ticks["last"])
        ticks["last"] = now
    timer = QTimer()
    timer.timeout.connect(tick)
    try:
        dialog = _shown_dialog("rpcblock:rpcblock_workflow", params)
    except Exception:  # noqa: BLE001 (reported, the check goes on)
        entry["error"] = traceback.format_exc()
        then(report)
        return
    started = time.monotonic()

    def done(ok, results):
        timer.stop()
        entry.update(ok=bool(ok), seconds=round(time.monotonic() - started, 2),
                     longest_pause_s=round(ticks["max_gap_s"], 3),
                     layers_after=len(QgsProject.instance().mapLayers()),
                     layer_names=sorted(l.name() for l in QgsProject.instance().mapLayers().values()),
                     orthoimages=len(glob.glob(os.path.join(out, "ortho", "*_ortho.tif"))))
        dialog.grab().save(os.path.join(OUT, "model_run.png"))
        dialog.close()
        QTimer.singleShot(0, lambda: then(report))
    dialog.algorithmFinished.connect(done)
    # The dialog must outlive this call, as the toolbox keeps the dialogs it
    # opens: deleted while the run goes on, its queued progress crashes QGIS.
    _run_model.dialog = dialog
    ticks["last"] = time.monotonic()
    timer.start(50)
    dialog.runAlgorithm()


def _styled(points, report):
    """The adjusted points of a run, with the style rpcblock gives them, on
    the map canvas (the legend in its own picture)."""
    import numpy as np
    from qgis.core import QgsProject, QgsVectorLayer
    from rpcblock.algorithms.styles import points_renderer
    from rpcblock.core.products.report import block_arrow_exaggeration

    # Alone on the map: the model runs before left their layers.
    QgsProject.instance().removeAllMapLayers()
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
        _plugin_manager(report, _finish)
    QTimer.singleShot(4000, grab)


def _finish(report):
    with open(os.path.join(OUT, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    # Layers were added: without this QGIS asks whether to save the project
    # and never exits.
    from qgis.core import QgsProject
    QgsProject.instance().clear()
    iface.actionExit().trigger()


QTimer.singleShot(3000, _check)
