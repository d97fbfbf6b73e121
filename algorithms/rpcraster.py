"""rpcblock:rpcraster — rasters with RPCs that QGIS and GDAL open, from RPC
files they do not read (OSSIM/OTB .geom, DIMAP RPC XML without pixels) or
from crops whose .geom describes the full scene."""

import os

from qgis.core import (QgsProcessingException, QgsProcessingOutputMultipleLayers,
                       QgsProcessingParameterFolderDestination,
                       QgsProcessingParameterMultipleLayers, QgsProcessingParameterNumber,
                       QgsProcessingParameterString)

from ..core.geometry.rpc import image_id_from_path
from ..core.geometry.rpcformats import read_rpc, write_rpc_vrt
from .base import RpcBlockAlgorithm
from .compat import NUMBER_INTEGER, SOURCE_FILE
from .corecall import run_core


class RpcRasterAlgorithm(RpcBlockAlgorithm):
    NAME = "rpcraster"
    GROUP_ID = "tools"
    FILES = "FILES"
    IMAGE_IDS = "IMAGE_IDS"
    WIDTH = "WIDTH"
    HEIGHT = "HEIGHT"
    OUTPUT_FOLDER = "OUTPUT_FOLDER"
    OUTPUT_LAYERS = "OUTPUT_LAYERS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Rasters with RPCs from RPC files")

    def tags(self):
        return self.tr("rpc,geom,ossim,otb,dimap,vrt,crop,import").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Writes one VRT per input that QGIS, GDAL and rpcblock open as an image with RPCs.\n\n"
            "Inputs: OSSIM/OTB .geom keyword lists and DIMAP RPC XML files (RPC_*.XML) without "
            "their pixels (the VRT is an empty band of the image's size, enough for the block "
            "adjustment), or rasters with a .geom of the same base name (the VRT reads their "
            "pixels). A raster without CRS whose geotransform maps its pixels to full-scene "
            "sensor coordinates is a crop: its RPC is the scene's, shifted to the crop's first "
            "pixel.\n\n"
            "DIMAP counts pixels from 1: its offsets lose one pixel, as in GDAL. The image id "
            "of each VRT is its file name: the input's base name, or the ids given (comma "
            "separated, in the order of the inputs), which must match the measurement table.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.addParameter(QgsProcessingParameterMultipleLayers(
            self.FILES, self.tr("RPC files or rasters with a .geom"), layerType=SOURCE_FILE))
        self.addParameter(QgsProcessingParameterString(
            self.IMAGE_IDS, self.tr("Image ids (empty: the file names)"),
            optional=True))
        for key, label in ((self.WIDTH, "Image width, pixels (0: from the RPC file)"),
                           (self.HEIGHT, "Image height, pixels (0: from the RPC file)")):
            self.addParameter(QgsProcessingParameterNumber(
                key, self.tr(label), type=NUMBER_INTEGER, defaultValue=0, minValue=0,
                maxValue=10_000_000))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT_FOLDER, self.tr("Folder for the VRTs")))
        self.addOutput(QgsProcessingOutputMultipleLayers(self.OUTPUT_LAYERS, self.tr("VRTs")))

    def process(self, parameters, context, feedback):
        files = self.parameterAsFileList(parameters, self.FILES, context)
        if not files:
            raise QgsProcessingException(self.tr("No file given."))
        ids_text = self.parameterAsString(parameters, self.IMAGE_IDS, context).strip()
        ids = [i.strip() for i in ids_text.split(",")] if ids_text else \
            [image_id_from_path(f) for f in files]
        if len(ids) != len(files) or not all(ids):
            raise QgsProcessingException(self.tr(
                "{} image ids given for {} files; give one per file, in their order.").format(
                    len(ids), len(files)))
        if len(set(ids)) != len(ids):
            raise QgsProcessingException(self.tr("Image ids must be unique: {}").format(
                ", ".join(ids)))
        folder = self.parameterAsString(parameters, self.OUTPUT_FOLDER, context)
        # Everything is read before anything is written.
        models = [run_core(read_rpc, f, i) for f, i in zip(files, ids)]
        width = self.parameterAsInt(parameters, self.WIDTH, context)
        height = self.parameterAsInt(parameters, self.HEIGHT, context)
        for f, m in zip(files, models):
            pixels = not m.source.lower().endswith((".geom", ".xml"))
            if not pixels and (m.width is None or m.height is None) and not (width and height):
                raise QgsProcessingException(self.tr(
                    "{} does not state the image size (its validity domain overruns the image); "
                    "give WIDTH and HEIGHT.").format(f))
        os.makedirs(folder, exist_ok=True)
        out = []
        for f, image_id, m in zip(files, ids, models):
            path = os.path.join(folder, image_id + ".vrt")
            md = m.to_metadata()
            pixels = None if m.source.lower().endswith((".geom", ".xml")) else m.source
            run_core(write_rpc_vrt, path, md, m.width or width, m.height or height, pixels)
            crop = m.extra.get("CROP_OFFSET")
            feedback.pushInfo(self.tr("{}: {} x {} pixels{}{} -> {}").format(
                image_id, m.width, m.height, ", pixels of " + f if pixels else ", no pixels",
                ", crop at scene column/row " + crop if crop else "", path))
            out.append(path)
        return {self.OUTPUT_FOLDER: folder, self.OUTPUT_LAYERS: out}
