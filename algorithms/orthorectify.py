"""rpcblock:orthorectify — orthoimages from images with (refined) RPCs and a DEM."""

import math
import os

from qgis.core import (QgsProcessingContext, QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterCrs, QgsProcessingParameterEnum,
                       QgsProcessingParameterFile, QgsProcessingParameterFolderDestination,
                       QgsProcessingParameterNumber)

from ..core.data.heights import HEIGHT_UNITS
from ..core.geometry.dem import VerticalReference
from ..core.products.accuracy import utm_epsg
from ..core.products.export import Staging
from ..core.products.ortho import dem_cover, ortho_size, orthorectify
from . import inputs
from .adjustment_params import DEM_HEIGHT_UNIT, dem_unit_parameters
from .base import RpcBlockAlgorithm
from .compat import FILE_FOLDER, FLAG_OPTIONAL, NUMBER_DOUBLE
from .corecall import run_core
from .i18n import tr
from .params import DEM, DEM_VERTICAL, advanced, dem_parameters, image_parameters

RESAMPLING = ["near", "bilinear", "cubic"]
#: MAX_PIXELS's default: 10^9 pixels per orthoimage.
DEFAULT_MAX_PIXELS = 1e9
#: Metres per degree of latitude (WGS84, mean), for the hint of a
#: resolution in degrees.
METRES_PER_DEGREE = 111_320.0


def check_size(image_id, size, resolution, limit, lat):
    """Refuse, naming the image and the size, an orthoimage (``size``, an
    ortho.OrthoSize at ``resolution`` target CRS units) of fewer than 2
    pixels a side or of more than ``limit`` pixels (0: no limit); ``lat``
    (degrees) turns a resolution in degrees into metres for the message."""
    if min(size.width, size.height) < 2:
        if size.geographic:
            raise QgsProcessingException(tr(
                "Image '{}': RESOLUTION {:g} is in degrees in the geographic target CRS "
                "(about {:,.0f} m on the ground), which makes a {} x {} pixel orthoimage. For "
                "{:g} m give about {:.3g} degrees, or leave TARGET_CRS empty (UTM, "
                "metres).").format(
                    image_id, resolution, resolution * METRES_PER_DEGREE, size.width,
                    size.height, resolution,
                    resolution / (METRES_PER_DEGREE * max(math.cos(math.radians(lat)), 0.01))))
        raise QgsProcessingException(tr(
            "Image '{}': RESOLUTION {:g} makes a {} x {} pixel orthoimage; give a resolution "
            "finer than the image's footprint ({:g} x {:g} target CRS units).").format(
                image_id, resolution, size.width, size.height,
                size.bounds[2] - size.bounds[0], size.bounds[3] - size.bounds[1]))
    if limit > 0 and size.pixels > limit:
        raise QgsProcessingException(tr(
            "Image '{}': at RESOLUTION {:g} the orthoimage would have {:,} x {:,} = {:.3g} "
            "pixels, more than the limit of {:.3g} (MAX_PIXELS). Check the resolution's unit "
            "(target CRS units: metres for UTM, degrees for a geographic CRS), or raise "
            "MAX_PIXELS (0: no limit).").format(image_id, resolution, size.width, size.height,
                                               float(size.pixels), limit))


class OrthorectifyAlgorithm(RpcBlockAlgorithm):
    NAME = "orthorectify"
    GROUP_ID = "tools"
    RESOLUTION = "RESOLUTION"
    TARGET_CRS = "TARGET_CRS"
    RESAMPLING = "RESAMPLING"
    RPC_FOLDER = "RPC_FOLDER"
    MAX_PIXELS = "MAX_PIXELS"
    OUTPUT_FOLDER = "OUTPUT_FOLDER"
    N_IMAGES = "N_IMAGES"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Orthorectify images")

    def tags(self):
        return self.tr("ortho,orthoimage,gdalwarp,rpc,dem").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Warps every image onto the DEM with its RPCs through GDAL's warper: give the refined "
            "images (the refined RPC folder of an adjustment, or of Export refined RPCs) to get orthoimages "
            "that agree with each other and with the GCPs. DEM heights referenced to EGM96 or "
            "EGM2008 are handled (the run fails when the geoid grid is missing). One GeoTIFF per "
            "image, image_id_ortho.tif, in the target CRS (default: the UTM zone of the first "
            "image) at the given resolution.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        self.add_parameters(dem_parameters())
        for unit in dem_unit_parameters():
            # Optional, so that models saved before it existed keep working.
            unit.setFlags(unit.flags() | FLAG_OPTIONAL)
            self.addParameter(unit)
        self.addParameter(QgsProcessingParameterNumber(
            self.RESOLUTION, self.tr("Resolution (target CRS units, metres for UTM)"),
            type=NUMBER_DOUBLE, defaultValue=5.0, minValue=1e-9))
        self.addParameter(QgsProcessingParameterCrs(
            self.TARGET_CRS, self.tr("Target CRS (empty: UTM zone of the block)"), optional=True))
        self.addParameter(QgsProcessingParameterEnum(
            self.RESAMPLING, self.tr("Resampling"), options=RESAMPLING, defaultValue=1))
        rpc = QgsProcessingParameterFile(
            self.RPC_FOLDER, self.tr("Folder of refined RPCs (image_id.vrt)"),
            behavior=FILE_FOLDER, optional=True)
        rpc.setHelp(self.tr("OUTPUT_RPC_FOLDER of an adjustment or of rpcblock:exportrpc: each "
                            "image is then replaced by its refined VRT there."))
        self.addParameter(rpc)
        limit = QgsProcessingParameterNumber(
            self.MAX_PIXELS, self.tr("Largest orthoimage (pixels, 0: no limit)"),
            type=NUMBER_DOUBLE, defaultValue=DEFAULT_MAX_PIXELS, minValue=0.0, optional=True)
        limit.setHelp(self.tr(
            "An orthoimage with more pixels is refused before any work, with the size it "
            "would have: a resolution given in the wrong unit (centimetres for metres, "
            "metres for degrees) otherwise runs for hours and fills the disk. The default, "
            "10^9 pixels, is a 31,623 x 31,623 image. Optional, so that models saved before "
            "it existed keep working."))
        self.addParameter(advanced(limit))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT_FOLDER, self.tr("Output folder")))
        self.addOutput(QgsProcessingOutputNumber(self.N_IMAGES, self.tr("Orthoimages written")))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        rpc_folder = self.parameterAsFile(parameters, self.RPC_FOLDER, context)
        if rpc_folder:
            from ..core.geometry.rpcformats import read_rpc
            for image_id in list(models):
                path = os.path.join(rpc_folder, image_id + ".vrt")
                if not os.path.exists(path):
                    raise QgsProcessingException(
                        f"The refined RPC folder has no {image_id}.vrt for image '{image_id}'.")
                models[image_id] = run_core(read_rpc, path, image_id)
        dem = inputs.raster_source(self, parameters, DEM, context)
        vertical = VerticalReference(self.parameterAsEnum(parameters, DEM_VERTICAL, context))
        crs = self.parameterAsCrs(parameters, self.TARGET_CRS, context)
        if crs.isValid() and crs.authid().upper().startswith("EPSG:"):
            target = int(crs.authid().split(":")[1])
        elif crs.isValid():
            target = crs.toWkt()         # any CRS QGIS accepts, e.g. a PROJ string
        else:
            first = next(iter(models.values()))
            target = utm_epsg(first.lon_off, first.lat_off)
        # Every image is checked against the DEM before anything is written;
        # its heights must be plausible under the images' footprints (a
        # topo-bathymetric DEM's sea floor elsewhere is only a note).
        unit = HEIGHT_UNITS[self.parameterAsEnum(parameters, DEM_HEIGHT_UNIT, context)]
        core_dem = inputs.read_dem_file(dem, int(vertical.value), footprints=models, unit=unit)
        if core_dem.range_note:
            feedback.pushInfo(core_dem.range_note)
        for image_id, m in sorted(models.items()):
            cover = run_core(dem_cover, m, core_dem)
            if cover == 0.0:
                raise QgsProcessingException(self.tr(
                    "The DEM {} does not cover image '{}': no height under its footprint. Give a "
                    "DEM that covers the images.").format(dem, image_id))
            if cover < 1.0:
                feedback.pushWarning(self.tr(
                    "The DEM covers about {:.0f} % of image '{}'; the rest of its orthoimage is "
                    "nodata.").format(100.0 * cover, image_id))
        folder = self.parameterAsString(parameters, self.OUTPUT_FOLDER, context)
        res = self.parameterAsDouble(parameters, self.RESOLUTION, context)
        resampling = RESAMPLING[self.parameterAsEnum(parameters, self.RESAMPLING, context)]
        limit = self.parameterAsDouble(parameters, self.MAX_PIXELS, context)
        for image_id, m in sorted(models.items()):
            check_size(image_id, run_core(ortho_size, m, core_dem, res, target), res, limit,
                       m.lat_off)
        # Moved in together: a failure or a cancel leaves no orthoimage behind.
        done = []
        with Staging(folder) as staging:
            for k, (image_id, m) in enumerate(sorted(models.items())):
                if feedback.isCanceled():
                    raise QgsProcessingException(self.tr("Cancelled; no orthoimage written."))
                name = image_id + "_ortho.tif"
                run_core(orthorectify, m.source, dem, staging.path(name),
                         res, target, vertical, resampling=resampling, height_unit=unit)
                done.append(name)
                feedback.setProgress(100.0 * (k + 1) / len(models))
            written = staging.commit(done)
        for path in written:
            feedback.pushInfo(self.tr("-> {}").format(path))
            # A folder output loads nothing by itself: the orthoimages are
            # opened in the project once the run ends (desktop runs; a
            # headless run has no project to load into).
            if context.project() is not None:
                context.addLayerToLoadOnCompletion(path, QgsProcessingContext.LayerDetails(
                    os.path.splitext(os.path.basename(path))[0], context.project()))
        return {self.OUTPUT_FOLDER: folder, self.N_IMAGES: len(done)}
