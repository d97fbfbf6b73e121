#!/usr/bin/env python3
"""Build the graphical-modeler models shipped with the plugin:
models/rpcblock_workflow.model3 (geoposition -> exportrpc -> orthorectify) and
models/rpcblock_matched_workflow.model3 (matchtiepoints, merged with the
measurements of the surveyed points -> the same chain) and
models/rpcblock_reference_workflow.model3 (matchtiepoints -> referencegcps,
ground control from a reference orthoimage -> the same chain). Run after
changing an algorithm's parameters:

    source scripts/env.sh && .venv/bin/python scripts/build_model.py
"""

import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _raster_input(name, description):
    """A single-raster input of a model, declared in the file as a file
    (``provider.RASTER_FILE_INPUT`` in its metadata).

    QGIS checks a raster layer input given by path by making a layer of the
    file, which computes its statistics; GDAL keeps them beside the file
    (``.aux.xml``) or rewrites a VRT with them. The provider's registered
    model declares the input a raster layer again (layers of the project in
    the dialog), whose paths its own parameter takes unopened; a file input
    keeps a model run by its path (``qgis_process run models/x.model3``)
    from opening the file too."""
    from qgis.core import QgsProcessingParameterFile

    from rpcblock.algorithms.compat import FILE_BEHAVIOR_FILE
    from rpcblock.provider import RASTER_FILE_INPUT
    parameter = QgsProcessingParameterFile(
        name, description, behavior=FILE_BEHAVIOR_FILE,
        fileFilter="Rasters (*.tif *.tiff *.vrt *.hgt *.img *.jp2 *.dt1 *.dt2);;All files (*)")
    parameter.setMetadata({RASTER_FILE_INPUT: True})
    return parameter


def _inputs(with_measurements=True, with_matching=False, with_reference=False):
    """The model's inputs, in the order the dialog shows them."""
    from qgis.core import (QgsProcessingParameterEnum, QgsProcessingParameterFeatureSource,
                           QgsProcessingParameterMultipleLayers, QgsProcessingParameterNumber)

    from rpcblock.algorithms.compat import (NUMBER_DOUBLE, NUMBER_INTEGER, SOURCE_RASTER,
                                            SOURCE_VECTOR_ANY, SOURCE_VECTOR_POINT)
    out = [QgsProcessingParameterMultipleLayers(
        "IMAGES", "Images with RPCs" + (" and pixels" if with_matching else ""),
        layerType=SOURCE_RASTER)]
    if with_measurements:
        out.append(QgsProcessingParameterFeatureSource(
            "MEASUREMENTS", "Image measurements (tie points, GCPs, check points)",
            types=[SOURCE_VECTOR_ANY]))
    if with_reference:
        out += [_raster_input("REFERENCE", "Reference orthoimage"),
                QgsProcessingParameterNumber(
                    "MAX_SHIFT_M", "Search radius around the RPC prediction (metres)",
                    type=NUMBER_DOUBLE, defaultValue=50.0, minValue=1.0),
                QgsProcessingParameterNumber(
                    "POINTS_PER_IMAGE", "Reference GCPs per image (grid nodes)",
                    type=NUMBER_INTEGER, defaultValue=100, minValue=4)]
    if with_matching:
        out.append(QgsProcessingParameterNumber(
            "POINTS_PER_PAIR", "Tie points per overlapping pair (target)",
            type=NUMBER_INTEGER, defaultValue=300, minValue=10))
        if not with_reference:
            out.append(QgsProcessingParameterFeatureSource(
                "MEASUREMENTS", "GCP and check point measurements",
                types=[SOURCE_VECTOR_ANY], optional=True))
    if not with_reference:
        out += [QgsProcessingParameterFeatureSource("GCPS", "Ground control points",
                                                    types=[SOURCE_VECTOR_POINT], optional=True),
                QgsProcessingParameterFeatureSource("CHECKPOINTS", "Check points",
                                                    types=[SOURCE_VECTOR_POINT], optional=True)]
    out += [
        _raster_input("DEM", "DEM"),
        QgsProcessingParameterEnum("DEM_VERTICAL", "DEM heights are referenced to",
                                   options=["WGS84 ellipsoid", "EGM96 geoid", "EGM2008 geoid",
                                            "Auto: the DEM's vertical CRS"],
                                   defaultValue=3),
        QgsProcessingParameterNumber("DEM_SIGMA", "DEM height sigma (metres)", type=NUMBER_DOUBLE,
                                     defaultValue=5.0, minValue=1e-3),
        QgsProcessingParameterEnum("METHOD", "Method",
                                   options=["Planar", "Planar + L1", "3D bundle adjustment",
                                            "Adaptive (3D points, DEM heights observed)"],
                                   defaultValue=3),
        QgsProcessingParameterNumber("RESOLUTION", "Orthoimage resolution (metres)",
                                     type=NUMBER_DOUBLE, defaultValue=5.0, minValue=1e-3),
    ]
    return out


def build(path, matching=False, reference=False):
    """Write one model: [matchtiepoints [-> referencegcps] ->] geoposition
    -> exportrpc -> orthorectify (``reference`` implies ``matching``).
    Every child parameter the model does not connect gets the child's
    default as a fixed value (the designer's validation asks for a value of
    each), and every output a label."""
    from qgis.core import (QgsApplication, QgsProcessingModelAlgorithm,
                           QgsProcessingModelChildAlgorithm,
                           QgsProcessingModelChildParameterSource as Src,
                           QgsProcessingModelOutput, QgsProcessingModelParameter)
    from qgis.PyQt.QtCore import QPointF

    matching = matching or reference
    if reference:
        m = QgsProcessingModelAlgorithm(
            "Ground control from a reference image, tie points, geo-position, export RPCs "
            "and orthorectify", "Block adjustment", "adjustment")
        m.setHelpContent({"ALG_DESC": (
            "For blocks without a survey: matches tie points in the pixels of every "
            "overlapping pair, derives ground control points from a reference orthoimage and "
            "the DEM (their plane sigma the reference's GSD, their height sigma the DEM's), "
            "geo-positions the block with both, writes refined RPCs of every image and "
            "orthorectifies the images with them.")})
    elif matching:
        m = QgsProcessingModelAlgorithm(
            "Match tie points, geo-position, export RPCs and orthorectify",
            "Block adjustment", "adjustment")
        m.setHelpContent({"ALG_DESC": (
            "Matches tie points in the pixels of every overlapping pair, geo-positions the block "
            "with them (and with the GCPs and check points, when their measurements are given), "
            "writes refined RPCs of every image and orthorectifies the images with them. Try it "
            "on a block simulated with rendered images (Simulate a block, Render images).")})
    else:
        m = QgsProcessingModelAlgorithm("Geo-position, export RPCs and orthorectify",
                                        "Block adjustment", "adjustment")
        m.setHelpContent({"ALG_DESC": (
            "Geo-positions a block (the adaptive method by default), writes refined RPCs of "
            "every image and orthorectifies the images with them. Simulate a block first "
            "(Simulate a block) to try it.")})
    inputs = _inputs(with_measurements=not matching, with_matching=matching,
                     with_reference=reference)
    for k, p in enumerate(inputs):
        mp = QgsProcessingModelParameter(p.name())
        mp.setPosition(QPointF(140, 60 + 80 * k))
        m.addModelParameter(p, mp)
    m.setParameterOrder([p.name() for p in inputs])
    registry = QgsApplication.processingRegistry()

    def child(alg_id, cid, label, x, y, sources, outputs):
        alg = registry.algorithmById(alg_id)
        c = QgsProcessingModelChildAlgorithm(alg_id)
        c.setChildId(cid)
        c.setDescription(label)
        c.setPosition(QPointF(x, y))
        for key, src in sources.items():
            c.addParameterSources(key, src if isinstance(src, list) else [src])
        for d in alg.parameterDefinitions():
            if d.isDestination() or d.name() in sources or d.defaultValue() is None:
                continue
            c.addParameterSources(d.name(), [Src.fromStaticValue(d.defaultValue())])
        outs = {}
        for n, (key, name, description) in enumerate(outputs):
            o = QgsProcessingModelOutput(name, description)
            o.setChildId(cid)
            o.setChildOutputName(key)
            # Output boxes to the right of their algorithm, one under the
            # other, not over the next algorithm.
            o.setPosition(QPointF(x + 330, y - 60 + 50 * n))
            outs[name] = o
        c.setModelOutputs(outs)
        m.addChildAlgorithm(c)
        return c

    p = Src.fromModelParameter
    measurements = p("MEASUREMENTS")
    gcps, checkpoints = p("GCPS"), p("CHECKPOINTS")
    y0 = 120
    if reference:
        child("rpcblock:matchtiepoints", "matchtiepoints", "Match tie points", 520, y0, {
            "IMAGES": p("IMAGES"), "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
            "POINTS_PER_PAIR": p("POINTS_PER_PAIR")},
            [("OUTPUT_TIE_POINTS", "MATCHED_TIE_POINTS", "Matched tie points on the ground")])
        # The reference GCPs' measurements with the tie points appended: one
        # table for geoposition.
        child("rpcblock:referencegcps", "referencegcps", "Ground control from the reference",
              520, y0 + 180, {
                  "IMAGES": p("IMAGES"), "REFERENCE": p("REFERENCE"), "DEM": p("DEM"),
                  "DEM_VERTICAL": p("DEM_VERTICAL"), "DEM_SIGMA": p("DEM_SIGMA"),
                  "MAX_SHIFT_M": p("MAX_SHIFT_M"), "POINTS_PER_IMAGE": p("POINTS_PER_IMAGE"),
                  "TIE_MEASUREMENTS": Src.fromChildOutput("matchtiepoints",
                                                          "OUTPUT_MEASUREMENTS")},
              [("OUTPUT_GCPS", "REFERENCE_GCPS", "Reference GCPs")])
        measurements = Src.fromChildOutput("referencegcps", "OUTPUT_MEASUREMENTS")
        gcps = Src.fromChildOutput("referencegcps", "OUTPUT_GCPS")
        checkpoints = None
        y0 += 360
    elif matching:
        child("rpcblock:matchtiepoints", "matchtiepoints", "Match tie points", 520, y0, {
            "IMAGES": p("IMAGES"), "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
            "POINTS_PER_PAIR": p("POINTS_PER_PAIR")},
            [("OUTPUT_TIE_POINTS", "MATCHED_TIE_POINTS", "Matched tie points on the ground")])
        # The matched tie points and, when given, the measured GCPs and check
        # points: geoposition reads one table, so the model merges them.
        child("native:mergevectorlayers", "merge", "Tie points and surveyed points", 520,
              y0 + 180, {"LAYERS": [Src.fromChildOutput("matchtiepoints", "OUTPUT_MEASUREMENTS"),
                                    p("MEASUREMENTS")]}, [])
        measurements = Src.fromChildOutput("merge", "OUTPUT")
        y0 += 360
    sources = {"IMAGES": p("IMAGES"), "MEASUREMENTS": measurements, "GCPS": gcps,
               "CHECKPOINTS": checkpoints, "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
               "DEM_SIGMA": p("DEM_SIGMA"), "METHOD": p("METHOD")}
    child("rpcblock:geoposition", "geoposition", "Geo-position the block", 520, y0,
          {k: v for k, v in sources.items() if v is not None},
        [("OUTPUT_POINTS", "ADJUSTED_POINTS", "Adjusted points"),
         ("OUTPUT_IMAGES", "IMAGE_PARAMETERS", "Image parameters"),
         ("OUTPUT_RESIDUALS", "RESIDUALS", "Residuals per measurement"),
         ("OUTPUT_REPORT", "REPORT", "Block adjustment report")])
    child("rpcblock:exportrpc", "exportrpc", "Export refined RPCs", 520, y0 + 260, {
        "IMAGES": p("IMAGES"),
        "IMAGE_PARAMS": Src.fromChildOutput("geoposition", "OUTPUT_IMAGES")},
        [("OUTPUT_RPC_FOLDER", "REFINED_RPC_FOLDER", "Folder of refined RPCs")])
    child("rpcblock:orthorectify", "orthorectify", "Orthorectify", 520, y0 + 420, {
        "IMAGES": p("IMAGES"), "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
        "RESOLUTION": p("RESOLUTION"),
        "RPC_FOLDER": Src.fromChildOutput("exportrpc", "OUTPUT_RPC_FOLDER")},
        [("OUTPUT_FOLDER", "ORTHOIMAGE_FOLDER", "Folder of orthoimages")])
    ok, errors = m.validate()
    if not ok:
        raise SystemExit(f"{path}: the model does not validate: {errors}")
    if not m.toFile(path):
        raise SystemExit(f"could not write {path}")
    _stable_attribute_order(path)
    return path


def _stable_attribute_order(path):
    """Rewrite the model file with each element's attributes in one order
    (name, value, type): Qt writes them in its hash order, which changes from
    run to run, and a rebuilt model would differ in every line."""
    rank = {"name": 0, "value": 1, "type": 2}

    def ordered(match):
        attributes = sorted(re.findall(r'(\w+)="([^"]*)"', match.group(2)),
                            key=lambda kv: (rank.get(kv[0], 3), kv[0]))
        return "<{} {}{}>".format(match.group(1), " ".join(f'{k}="{v}"' for k, v in attributes),
                                  match.group(3))

    with open(path, encoding="utf-8") as f:
        text = f.read()
    with open(path, "w", encoding="utf-8") as f:
        f.write(re.sub(r"<(\w+) ([^<>]*?)(/?)>", ordered, text))


def main():
    from qgis.core import QgsApplication
    app = QgsApplication([], False)
    app.initQgis()
    sys.path.insert(0, "/usr/share/qgis/python/plugins")
    from processing.core.Processing import Processing
    Processing.initialize()
    from rpcblock.provider import RpcBlockProvider
    provider = RpcBlockProvider()
    QgsApplication.processingRegistry().addProvider(provider)
    print(build(os.path.join(ROOT, "models", "rpcblock_workflow.model3")))
    print(build(os.path.join(ROOT, "models", "rpcblock_matched_workflow.model3"), matching=True))
    print(build(os.path.join(ROOT, "models", "rpcblock_reference_workflow.model3"),
                reference=True))


if __name__ == "__main__":
    main()
