#!/usr/bin/env python3
"""Build models/rpcblock_workflow.model3, the graphical-modeler model shipped
with the plugin: load a block -> rpcblock:geoposition -> rpcblock:exportrpc ->
rpcblock:orthorectify. Run after changing an algorithm's parameters:

    source scripts/env.sh && .venv/bin/python scripts/build_model.py
"""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build(path):
    from qgis.core import (QgsProcessingModelAlgorithm, QgsProcessingModelChildAlgorithm,
                           QgsProcessingModelChildParameterSource as Src,
                           QgsProcessingModelOutput, QgsProcessingModelParameter,
                           QgsProcessingParameterEnum, QgsProcessingParameterFeatureSource,
                           QgsProcessingParameterMultipleLayers, QgsProcessingParameterNumber,
                           QgsProcessingParameterRasterLayer)

    from rpcblock.algorithms.compat import (NUMBER_DOUBLE, SOURCE_RASTER, SOURCE_VECTOR_ANY,
                                            SOURCE_VECTOR_POINT)

    m = QgsProcessingModelAlgorithm("Geo-position, export RPCs and orthorectify", "RPC Block Adjustment")
    m.setHelpContent({"ALG_DESC": (
        "Geo-positions a block (planar + L1 by default), writes refined RPCs of every image and "
        "orthorectifies the images with them. Simulate a block first with "
        "rpcblock:simulateblock to try it.")})
    inputs = [
        QgsProcessingParameterMultipleLayers("IMAGES", "Images with RPCs", layerType=SOURCE_RASTER),
        QgsProcessingParameterFeatureSource("MEASUREMENTS", "Image measurements",
                                            types=[SOURCE_VECTOR_ANY]),
        QgsProcessingParameterFeatureSource("GCPS", "Ground control points",
                                            types=[SOURCE_VECTOR_POINT], optional=True),
        QgsProcessingParameterFeatureSource("CHECKPOINTS", "Check points",
                                            types=[SOURCE_VECTOR_POINT], optional=True),
        QgsProcessingParameterRasterLayer("DEM", "DEM"),
        QgsProcessingParameterEnum("DEM_VERTICAL", "DEM heights are referenced to",
                                   options=["WGS84 ellipsoid", "EGM96 geoid", "EGM2008 geoid",
                                            "Auto: the DEM's vertical CRS (ellipsoid when it "
                                            "has none)"],
                                   defaultValue=3),
        QgsProcessingParameterNumber("DEM_SIGMA", "DEM height sigma (metres)", type=NUMBER_DOUBLE,
                                     defaultValue=5.0),
        QgsProcessingParameterEnum("METHOD", "Method",
                                   options=["Planar", "Planar + L1", "3D bundle adjustment",
                                            "Adaptive: 3D points with DEM heights as "
                                            "observations"],
                                   defaultValue=3),
        QgsProcessingParameterNumber("RESOLUTION", "Orthoimage resolution (metres)",
                                     type=NUMBER_DOUBLE, defaultValue=5.0),
    ]
    for k, p in enumerate(inputs):
        mp = QgsProcessingModelParameter(p.name())
        mp.setPosition(__import__("qgis.PyQt.QtCore", fromlist=["QPointF"]).QPointF(120, 60 + 70 * k))
        m.addModelParameter(p, mp)

    def child(alg, cid, x, y, sources, outputs):
        from qgis.PyQt.QtCore import QPointF
        c = QgsProcessingModelChildAlgorithm(alg)
        c.setChildId(cid)
        c.setDescription(cid)
        c.setPosition(QPointF(x, y))
        for key, src in sources.items():
            c.addParameterSources(key, src if isinstance(src, list) else [src])
        outs = {}
        for key, name in outputs.items():
            o = QgsProcessingModelOutput(name)
            o.setChildId(cid)
            o.setChildOutputName(key)
            outs[name] = o
        c.setModelOutputs(outs)
        m.addChildAlgorithm(c)
        return c

    p = Src.fromModelParameter
    child("rpcblock:geoposition", "geoposition", 500, 200, {
        "IMAGES": p("IMAGES"), "MEASUREMENTS": p("MEASUREMENTS"), "GCPS": p("GCPS"),
        "CHECKPOINTS": p("CHECKPOINTS"), "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
        "DEM_SIGMA": p("DEM_SIGMA"), "METHOD": p("METHOD")},
        {"OUTPUT_POINTS": "POINTS", "OUTPUT_IMAGES": "IMAGE_PARAMETERS",
         "OUTPUT_RESIDUALS": "RESIDUALS", "OUTPUT_REPORT": "REPORT"})
    child("rpcblock:exportrpc", "exportrpc", 800, 300, {
        "IMAGES": p("IMAGES"), "IMAGE_PARAMS": Src.fromChildOutput("geoposition", "OUTPUT_IMAGES")},
        {"OUTPUT_RPC_FOLDER": "RPC_FOLDER"})
    child("rpcblock:orthorectify", "orthorectify", 1100, 400, {
        "IMAGES": p("IMAGES"), "DEM": p("DEM"), "DEM_VERTICAL": p("DEM_VERTICAL"),
        "RESOLUTION": p("RESOLUTION"),
        "RPC_FOLDER": Src.fromChildOutput("exportrpc", "OUTPUT_RPC_FOLDER")},
        {"OUTPUT_FOLDER": "ORTHO_FOLDER"})
    ok = m.toFile(path)
    if not ok:
        raise SystemExit(f"could not write {path}")
    return path


def main():
    from qgis.core import QgsApplication
    app = QgsApplication([], False)
    app.initQgis()
    sys.path.insert(0, "/usr/share/qgis/python/plugins")
    from processing.core.Processing import Processing
    Processing.initialize()
    from rpcblock.provider import RpcBlockProvider
    QgsApplication.processingRegistry().addProvider(RpcBlockProvider())
    print(build(os.path.join(ROOT, "models", "rpcblock_workflow.model3")))


if __name__ == "__main__":
    main()
