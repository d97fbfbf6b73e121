"""rpcblock:raytrace — initial ground positions of measured points on a DEM."""

from qgis.core import (QgsProcessingOutputNumber, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterNumber)

from ..core.geometry.raytrace import RayTraceSettings, TraceStatus, trace_points
from . import inputs
from .base import RpcBlockAlgorithm
from .compat import FLAG_ADVANCED, NUMBER_DOUBLE, WKB_POINTZ
from .corecall import progress_callback, run_core
from .layers import add_feature, make_fields, point_feature, wgs84
from .outputs import output_sink
from .params import PIXEL_HELP, dem_parameters, image_parameters, measurement_parameters

FIELDS = (("point_id", "str"), ("lon", "float"), ("lat", "float"), ("h", "float"),
          ("n_images", "int"), ("spread_m", "float"))


class RayTraceAlgorithm(RpcBlockAlgorithm):
    NAME = "raytrace"
    GROUP_ID = "tools"
    HEIGHT_TOLERANCE = "HEIGHT_TOLERANCE"
    OUTPUT = "OUTPUT"
    N_POINTS = "N_POINTS"
    N_FAILED = "N_FAILED"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Ray tracing onto a DEM")

    def tags(self):
        return self.tr("rpc,dem,intersection,monoplotting,initial values").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Puts every image measurement on the DEM by iterating height -> planimetric "
            "position (RPC) -> DEM height, starting from the RPC's HEIGHT_OFF, with a bracketing "
            "search along the ray where the iteration oscillates (steep terrain). Points seen in "
            "several images get the mean position and the DEM height there.\n\n"
            "Output: one PointZ feature per point in EPSG:4326, Z in metres above the WGS84 "
            "ellipsoid, with point_id, lon, lat, h, n_images and spread_m (largest distance in "
            "metres between an image's intersection and the mean: the disagreement of the "
            "unadjusted RPCs). Measurements whose ray misses the DEM are reported and left out.\n\n"
            + PIXEL_HELP)

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        self.add_parameters(measurement_parameters())
        self.add_parameters(dem_parameters())
        tol = QgsProcessingParameterNumber(
            self.HEIGHT_TOLERANCE, self.tr("Height convergence threshold (metres)"),
            type=NUMBER_DOUBLE, defaultValue=0.01, minValue=1e-6)
        tol.setFlags(tol.flags() | FLAG_ADVANCED)
        self.addParameter(tol)
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT, self.tr("Ray-traced points")))
        self.addOutput(QgsProcessingOutputNumber(self.N_POINTS, self.tr("Points written")))
        self.addOutput(QgsProcessingOutputNumber(
            self.N_FAILED, self.tr("Measurements whose ray missed the DEM")))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        meas = inputs.measurements(self, parameters, context, feedback)
        dem = inputs.dem(self, parameters, context, models)
        if dem.range_note:
            feedback.pushInfo(dem.range_note)
        settings = RayTraceSettings(
            height_tolerance=self.parameterAsDouble(parameters, self.HEIGHT_TOLERANCE, context))
        feedback.pushInfo(self.tr("{} measurements of {} points in {} images").format(
            len(meas), len(set(meas.point_id.tolist())), len(models)))
        est = run_core(trace_points, models, meas.point_id, meas.image_id, meas.sample,
                       meas.line, dem, settings,
                       progress=progress_callback(feedback, 0, 90))
        per = est.per_measurement
        failed = per.status != TraceStatus.OK
        for k in failed.nonzero()[0]:
            feedback.reportError(self.tr("Point '{}' in image '{}' (row {}): {}").format(
                meas.point_id[k], meas.image_id[k], meas.row[k],
                TraceStatus(per.status[k]).name.replace("_", " ").lower()))
        for k in per.outside_domain.nonzero()[0]:
            feedback.pushWarning(self.tr(
                "Point '{}' in image '{}' lies far outside the RPC's domain (extrapolated)").format(
                    meas.point_id[k], meas.image_id[k]))
        fields = make_fields(FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT, context, fields, WKB_POINTZ,
                                 wgs84())
        written = 0
        for k, pid in enumerate(est.point_id):
            if est.n_images[k] == 0:
                continue
            add_feature(sink, point_feature(fields, est.lon[k], est.lat[k], est.h[k], [
                str(pid), float(est.lon[k]), float(est.lat[k]), float(est.h[k]),
                int(est.n_images[k]), float(est.spread[k])]), self.tr("the points"), dest)
            written += 1
        feedback.setProgress(100)
        return {self.OUTPUT: dest, self.N_POINTS: written, self.N_FAILED: int(failed.sum())}
