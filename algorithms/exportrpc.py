"""rpcblock:exportrpc — refined (bias-compensated) RPCs from an image
parameter table of an earlier run."""

import math
import os

from qgis.core import (QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterBoolean, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterFolderDestination)

from . import inputs
from .base import RpcBlockAlgorithm
from .compat import SOURCE_VECTOR_ANY
from .layers import id_text
from .outputs import write_refined
from .params import advanced, image_parameters

PARAM_FIELDS = ("e0", "e1", "e2", "f0", "f1", "f2")


#: Largest plausible bias corrections: a shift of a whole image, and linear
#: terms of 5 % (pixels per pixel). Vendor RPC biases are metres to tens of
#: metres, a few to a few hundred pixels.
MAX_SHIFT_IMAGES = 1.0
MAX_LINEAR = 0.05


def check_parameters(image_id, values, rpc):
    """Refuse non-finite or absurd bias parameters (e0..f2 in pixels and
    pixels per pixel), naming the image and the parameter."""
    size = max(rpc.width or 0, rpc.height or 0, 2 * abs(rpc.samp_scale), 2 * abs(rpc.line_scale))
    for name, v in zip(PARAM_FIELDS, values):
        if not math.isfinite(v):
            raise QgsProcessingException(f"Image '{image_id}': {name} is not finite ({v}).")
        limit = MAX_SHIFT_IMAGES * size if name in ("e0", "f0") else MAX_LINEAR
        # The shifts are given at pixel (0, 0); the linear terms carry them
        # across the image.
        if name in ("e0", "f0"):
            k = 0 if name == "e0" else 3
            at_centre = values[k] + values[k + 1] * size / 2 + values[k + 2] * size / 2
            v = at_centre
        if abs(v) > limit:
            raise QgsProcessingException(
                f"Image '{image_id}': {name} = {v:g} is beyond any RPC bias (limit {limit:g} "
                f"{'pixels at the image centre' if name in ('e0', 'f0') else 'pixels per pixel'}"
                "); check the table.")


class ExportRpcAlgorithm(RpcBlockAlgorithm):
    NAME = "exportrpc"
    GROUP_ID = "tools"
    IMAGE_PARAMS = "IMAGE_PARAMS"
    OUTPUT_RPC_FOLDER = "OUTPUT_RPC_FOLDER"
    RPC_FOLDERS = ("OUTPUT_RPC_FOLDER",)
    FORCE_OUTPUT = "FORCE_OUTPUT"
    N_IMAGES = "N_IMAGES"
    MAX_FIT_ERROR_PX = "MAX_FIT_ERROR_PX"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Export refined RPCs")

    def tags(self):
        return self.tr("rpc,bias compensation,gdalwarp,export,sidecar").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Writes, for every image of an image parameter table (the image parameters written "
            "by an adjustment), RPCs that include the bias correction: a VRT named after the "
            "image id (image_id.vrt) over the original raster with the refined RPCs (open it in "
            "QGIS or give it to gdalwarp -rpc), and image_id_RPC.TXT, GDAL's sidecar format. "
            "The correction is folded in exactly where RPC00B allows it (shifts and same-axis terms; cross terms when the sample and "
            "line denominators are equal) and re-fitted on a 3D grid over the image and its "
            "height range otherwise; the fit error is reported per image.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.IMAGE_PARAMS, self.tr("Image parameters (written by an adjustment)"),
            types=[SOURCE_VECTOR_ANY]))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT_RPC_FOLDER, self.tr("Folder for the refined RPCs")))
        self.addParameter(advanced(QgsProcessingParameterBoolean(
            self.FORCE_OUTPUT, self.tr("Export the parameters of a run that did not converge"),
            defaultValue=False)))
        self.addOutput(QgsProcessingOutputNumber(self.N_IMAGES, self.tr("Images written")))
        self.addOutput(QgsProcessingOutputNumber(self.MAX_FIT_ERROR_PX,
                                                 self.tr("Largest fit error (pixels)")))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        table = self.parameterAsSource(parameters, self.IMAGE_PARAMS, context)
        if table is None:
            raise QgsProcessingException(self.tr(
                "No image parameter table (IMAGE_PARAMS): give the image parameters an "
                "adjustment wrote (OUTPUT_IMAGES); in the shipped model, write the "
                "geoposition step's image parameters (geoposition:IMAGE_PARAMETERS)."))
        names = table.fields().names()
        missing = [f for f in ("image_id",) + PARAM_FIELDS if f not in names]
        if missing:
            raise QgsProcessingException(
                f"The image parameter table lacks field(s) {', '.join(missing)}.")
        params = {}
        force = self.parameterAsBool(parameters, self.FORCE_OUTPUT, context)
        for f in table.getFeatures():
            image_id = id_text(f["image_id"])
            if "converged" in names and str(f["converged"]) in ("0", "0.0", "False") \
                    and not force:
                raise QgsProcessingException(
                    "The parameter table comes from an adjustment that did not converge "
                    f"(converged = 0 for image '{image_id}'); its refined RPCs would not be a "
                    "solution. Export them anyway with FORCE_OUTPUT.")
            if image_id not in models:
                raise QgsProcessingException(
                    f"The parameter table names image '{image_id}', which is not among the input "
                    "images.")
            if image_id in params:
                raise QgsProcessingException(
                    f"The parameter table holds image '{image_id}' twice; which row is meant "
                    "cannot be told.")
            try:
                values = [float(f[k]) for k in PARAM_FIELDS]
            except (TypeError, ValueError):
                raise QgsProcessingException(
                    f"Image '{image_id}': a parameter is not a number.") from None
            check_parameters(image_id, values, models[image_id])
            params[image_id] = values
        if not params:
            raise QgsProcessingException("The image parameter table holds no row.")
        missing = sorted(set(models) - set(params))
        if missing:
            feedback.pushWarning(self.tr(
                "{} of the {} input images have no row in the parameter table and get no refined "
                "RPC: {}").format(len(missing), len(models), ", ".join(missing[:10])))
        folder = self.parameterAsString(parameters, self.OUTPUT_RPC_FOLDER, context)
        os.makedirs(folder, exist_ok=True)
        n, worst = write_refined(models, params, folder, feedback)
        return {self.OUTPUT_RPC_FOLDER: folder, self.N_IMAGES: n, self.MAX_FIT_ERROR_PX: worst}
