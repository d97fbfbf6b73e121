"""rpcblock:exportrpc — refined (bias-compensated) RPCs from an image
parameter table of an earlier run."""

import os

from qgis.core import (QgsProcessingException, QgsProcessingOutputNumber, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterFolderDestination)

from ..core.export import export_refined
from .base import RpcBlockAlgorithm
from .compat import SOURCE_VECTOR_ANY
from .layers import read_images

PARAM_FIELDS = ("e0", "e1", "e2", "f0", "f1", "f2")


def write_refined(alg, models, params, folder, feedback):
    """Export and report; returns (number written, worst fit error in pixels)."""
    sources = {i: m.source for i, m in models.items()}
    out = alg.run_core(export_refined, models, params, folder, sources)
    worst = 0.0
    for image_id, (ref, vrt, _) in sorted(out.items()):
        worst = max(worst, ref.max_error)
        feedback.pushInfo(alg.tr("{}: refined RPC by {} (fit error {:.2e} px max) -> {}").format(
            image_id, ref.method, ref.max_error, vrt))
    return len(out), worst


class ExportRpcAlgorithm(RpcBlockAlgorithm):
    NAME = "exportrpc"
    GROUP_ID = "tools"
    IMAGE_PARAMS = "IMAGE_PARAMS"
    OUTPUT_RPC_FOLDER = "OUTPUT_RPC_FOLDER"
    N_IMAGES = "N_IMAGES"
    MAX_FIT_ERROR_PX = "MAX_FIT_ERROR_PX"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Export refined RPCs")

    def tags(self):
        return self.tr("rpc,bias compensation,gdalwarp,export,sidecar").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Writes, for every image of an image parameter table (OUTPUT_IMAGES of an "
            "adjustment), RPCs that include the bias correction: <image_id>.vrt, a VRT over the "
            "original raster with the refined RPCs (open it in QGIS or give it to gdalwarp -rpc), "
            "and <image_id>_RPC.TXT, GDAL's sidecar format. The correction is folded in exactly "
            "where RPC00B allows it (shifts and same-axis terms; cross terms when the sample and "
            "line denominators are equal) and re-fitted on a 3D grid over the image and its "
            "height range otherwise; the fit error is reported per image.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_image_parameters()
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.IMAGE_PARAMS, self.tr("Image parameters (OUTPUT_IMAGES of an adjustment)"),
            types=[SOURCE_VECTOR_ANY]))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT_RPC_FOLDER, self.tr("Folder for the refined RPCs")))
        self.addOutput(QgsProcessingOutputNumber(self.N_IMAGES, self.tr("Images written")))
        self.addOutput(QgsProcessingOutputNumber(self.MAX_FIT_ERROR_PX,
                                                 self.tr("Largest fit error (pixels)")))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS API)
        models = read_images(self.parameterAsLayerList(parameters, self.IMAGES, context))
        table = self.parameterAsSource(parameters, self.IMAGE_PARAMS, context)
        names = table.fields().names()
        missing = [f for f in ("image_id",) + PARAM_FIELDS if f not in names]
        if missing:
            raise QgsProcessingException(
                f"The image parameter table lacks field(s) {', '.join(missing)}.")
        params = {}
        for f in table.getFeatures():
            image_id = str(f["image_id"])
            if image_id not in models:
                raise QgsProcessingException(
                    f"The parameter table names image '{image_id}', which is not among the input "
                    "images.")
            try:
                params[image_id] = [float(f[k]) for k in PARAM_FIELDS]
            except (TypeError, ValueError):
                raise QgsProcessingException(
                    f"Image '{image_id}': a parameter is not a number.") from None
        folder = self.parameterAsString(parameters, self.OUTPUT_RPC_FOLDER, context)
        os.makedirs(folder, exist_ok=True)
        n, worst = write_refined(self, models, params, folder, feedback)
        return {self.OUTPUT_RPC_FOLDER: folder, self.N_IMAGES: n, self.MAX_FIT_ERROR_PX: worst}
