"""rpcblock:geoposition — the end-to-end run: ray tracing, then the adaptive
adjustment (default), the planar adjustment, planar + L1 refinement or the 3D
bundle adjustment."""

from qgis.core import (QgsProcessingException, QgsProcessingMultiStepFeedback,
                       QgsProcessingParameterBoolean, QgsProcessingParameterEnum,
                       QgsProcessingParameterNumber)

from ..core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
from ..core.adjust.blunders import remove_blunders
from ..core.adjust.bundle import BundleSettings, bundle_adjustment
from ..core.adjust.l1 import L1Settings, l1_refinement
from ..core.adjust.lp import highspy_available
from ..core.adjust.planar import PlanarSettings, planar_adjustment
from ..core.adjust.start import initial_state
from .adjustment import AdjustmentAlgorithm
from .compat import NUMBER_DOUBLE

METHODS = ["planar", "planar + L1", "bundle", "adaptive"]
#: METHOD indices; scripts rely on them, so new methods are appended.
PLANAR, PLANAR_L1, BUNDLE, ADAPTIVE = range(4)
ROBUST_STAGES = ["huber", "l1", "none"]
DEM_CORRECTIONS = ["gcps", "joint", "none"]


class GeopositionAlgorithm(AdjustmentAlgorithm):
    NAME = "geoposition"
    GROUP_ID = "adjustment"
    METHOD = "METHOD"
    L1_BOUND_PLANE = "L1_BOUND_PLANE"
    L1_BOUND_HEIGHT = "L1_BOUND_HEIGHT"
    L1_BOUND_BIAS = "L1_BOUND_BIAS"
    MIN_ANGLE = "MIN_ANGLE"
    REMOVE_BLUNDERS = "REMOVE_BLUNDERS"
    L1_POLISH = "L1_POLISH"
    ROBUST = "ROBUST"
    ESTIMATE_SIGMAS = "ESTIMATE_SIGMAS"
    DEM_CORRECTION = "DEM_CORRECTION"
    DEM_CLUSTER = "DEM_CLUSTER"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Geo-position an image block")

    def tags(self):
        return self.tr("block adjustment,bundle adjustment,weak convergence,rpc,gcp,tie points,"
                       "l1,highs,accuracy").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Adjusts the RPC biases of a block of satellite images with tie points and GCPs.\n\n"
            "Adaptive (default, for any block: nadir-only, stereo or mixed): every point has 3D "
            "coordinates and its DEM height is one more observation, weighted by the DEM sigma; "
            "the rays decide a point's height where they intersect well, the DEM where they do "
            "not. The sigmas of the tie-point and GCP measurements, of the DEM and of the "
            "linear bias terms are estimated from the data (the values given are the start), "
            "so the affine bias model acts as a shift where the images show no scale or "
            "rotation error. With 3 GCPs or more the DEM is corrected by an offset (and a tilt "
            "where the GCPs find one significant) fitted to the GCP heights, applied as far as "
            "it is significant. Blunders are found by Huber iterations, then least squares runs "
            "on the accepted measurements. A DEM's errors are correlated over kilometres: the "
            "DEM heights of points within 2 km of each other then weigh together like one for "
            "the image parameters, and each point takes its own DEM height at full weight. The "
            "adjusted points say where each height came from "
            "(height_source, dem_share).\n\n"
            "Planar: per image an affine bias correction in image space; unknowns are the "
            "six parameters per image and the planimetric coordinates of the points, whose "
            "heights are re-read from the DEM after every iteration (the method for nearly "
            "parallel images). Planar + L1: then refines biases and 3D points by "
            "minimising the sum of absolute weighted residuals (linear programs solved with "
            "HiGHS), with each point's DEM height as an observation and a DEM offset estimated "
            "from the GCP heights (6 GCPs or more); the L1 image parameters and DEM offset are "
            "the result (the seed paper's estimator), each point then intersected by least "
            "squares with them held (on its measurements L1 did not flag, its DEM height and a "
            "GCP's survey), or, with the L1 polish option, a least-squares planar adjustment "
            "on the measurements L1 did not flag. 3D bundle adjustment: "
            "conventional 3D least squares for well-converging blocks; points its rays cannot "
            "intersect are placed on the DEM, and it stops with a message only when too few "
            "points can be intersected.\n\n"
            "Check points are adjusted like tie points; their differences to the surveyed "
            "coordinates are reported in UTM metres (RMS in X, Y, plane and height). Outputs: "
            "adjusted points (PointZ, EPSG:4326, Z above the WGS84 ellipsoid), image parameters "
            "e0..f2 in pixels and pixels per pixel for coordinates in the RPC convention, and "
            "residuals per measurement with blunder flags (standardised residual above 4).\n\n"
            "Data as delivered: identical duplicate rows are kept once, conflicting ones left "
            "out; tie points seen in one image, GCPs nobody measured, measurements of images not "
            "given and images without measurements are left out; check points seen once are "
            "placed on the DEM; DEM holes are interpolated. Each case is a warning with counts "
            "and the first ids, a 'status' in the residuals and points, and a line of the "
            "report's Data section; the Strict option stops on them instead. Without GCPs the "
            "block keeps the vendor RPCs' absolute position (free network).")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_image_parameters()
        self.add_measurement_parameters()
        self.add_point_layers()
        self.add_dem_parameters()
        self.add_model_parameters()
        self.addParameter(QgsProcessingParameterEnum(
            self.METHOD, self.tr("Method"), options=[
                self.tr("Planar"), self.tr("Planar + L1"), self.tr("3D bundle adjustment"),
                self.tr("Adaptive (3D points, DEM heights observed)")],
            defaultValue=ADAPTIVE))
        rb = QgsProcessingParameterBoolean(
            self.REMOVE_BLUNDERS, self.tr("Remove flagged measurements and adjust again"),
            defaultValue=False)
        rb.setHelp(self.tr("Iterative data snooping: after each adjustment the worst measurement "
                           "of every point whose standardised residual exceeds 4 is left out, "
                           "until none is left (at most 10 rounds)."))
        self.addParameter(rb)
        for key, label, default in (
                (self.L1_BOUND_PLANE, "L1: initial bound of planimetric corrections (metres)", 20.0),
                (self.L1_BOUND_HEIGHT, "L1: initial bound of height corrections (metres)", 20.0),
                (self.L1_BOUND_BIAS, "L1: initial bound of bias corrections (pixels)", 2.0)):
            self.add_advanced(QgsProcessingParameterNumber(
                key, self.tr(label), type=NUMBER_DOUBLE, defaultValue=default, minValue=0.0))
        self.add_method_options()
        self.add_outputs()

    def add_method_options(self):
        """Advanced options of the L1, the bundle and the adaptive methods,
        one method after the other (the dialog has one advanced group)."""
        self.add_advanced(QgsProcessingParameterBoolean(
            self.L1_POLISH, self.tr("L1: least-squares planar polish on the measurements L1 "
                                    "did not flag"), defaultValue=False))
        self.add_advanced(QgsProcessingParameterNumber(
            self.MIN_ANGLE, self.tr("Bundle: smallest acceptable intersection angle (degrees)"),
            type=NUMBER_DOUBLE, defaultValue=5.0, minValue=0.0))
        self.add_advanced(QgsProcessingParameterEnum(
            self.ROBUST, self.tr("Adaptive: blunder search before least squares"),
            options=[self.tr("Huber iterations"), self.tr("Huber iterations, then L1 programs"),
                     self.tr("None")], defaultValue=0))
        self.add_advanced(QgsProcessingParameterBoolean(
            self.ESTIMATE_SIGMAS, self.tr("Adaptive: estimate the sigmas of the measurements, "
                                          "the DEM and the linear bias terms from the data"),
            defaultValue=True))
        p = QgsProcessingParameterEnum(
            self.DEM_CORRECTION, self.tr("Adaptive: DEM correction (3 GCPs or more)"),
            options=[self.tr("From the GCP heights"),
                     self.tr("Estimated with the adjustment (GCPs and stereo points)"),
                     self.tr("None")], defaultValue=0)
        p.setHelp(self.tr("An offset (and a tilt where the GCPs find one significant) of the DEM "
                          "against the GCP heights. Estimating it with the adjustment also uses "
                          "the points whose rays see their heights: better on small stereo "
                          "blocks, but on large blocks with few GCPs it follows the rays' own "
                          "height datum."))
        self.add_advanced(p)
        p = QgsProcessingParameterNumber(
            self.DEM_CLUSTER, self.tr("Adaptive: distance over which the DEM's errors are "
                                      "correlated (m)"),
            type=NUMBER_DOUBLE, minValue=0.0, defaultValue=AdaptiveSettings.dem_cluster)
        p.setHelp(self.tr("The DEM heights of points closer than this weigh together like one "
                          "in the image parameters (each point still takes its own DEM height "
                          "at full weight): thousands of matched tie points would otherwise "
                          "count the DEM's local error thousands of times. 0 takes every DEM "
                          "height as independent."))
        self.add_advanced(p)

    def l1_settings(self, parameters, context):
        d = self.parameterAsDouble
        return L1Settings(
            max_iterations=self.parameterAsInt(parameters, self.MAX_ITERATIONS, context),
            bound_plane=d(parameters, self.L1_BOUND_PLANE, context),
            bound_height=d(parameters, self.L1_BOUND_HEIGHT, context),
            bound_bias=d(parameters, self.L1_BOUND_BIAS, context),
            tol_plane=d(parameters, self.TOL_PLANE, context),
            tol_height=d(parameters, self.TOL_HEIGHT, context),
            polish=self.parameterAsBool(parameters, self.L1_POLISH, context),
            precision=self.parameterAsBool(parameters, self.PRECISION, context))

    def adaptive_settings(self, parameters, context):
        d = self.parameterAsDouble
        return AdaptiveSettings(
            max_iterations=self.parameterAsInt(parameters, self.MAX_ITERATIONS, context),
            tol_plane=d(parameters, self.TOL_PLANE, context),
            tol_height=d(parameters, self.TOL_HEIGHT, context),
            precision=self.parameterAsBool(parameters, self.PRECISION, context),
            robust=ROBUST_STAGES[self.parameterAsEnum(parameters, self.ROBUST, context)],
            estimate_sigmas=self.parameterAsBool(parameters, self.ESTIMATE_SIGMAS, context),
            dem_correction=DEM_CORRECTIONS[self.parameterAsEnum(parameters, self.DEM_CORRECTION,
                                                                context)],
            dem_cluster=d(parameters, self.DEM_CLUSTER, context))

    def process(self, parameters, context, feedback):
        method = self.parameterAsEnum(parameters, self.METHOD, context)
        steps = QgsProcessingMultiStepFeedback(4, feedback)
        problem, dem = self.read_problem(parameters, context, feedback)
        steps.setCurrentStep(1)
        steps.pushInfo(self.tr("Ray tracing onto the DEM"))
        with self.stage("ray tracing"):
            state, est = self.run_core(initial_state, problem, dem,
                                       progress=self.progress_callback(steps))
        domain_warnings = self.report_domain(problem, est, steps)
        if steps.isCanceled():
            raise QgsProcessingException(self.tr("Cancelled."))
        d = self.parameterAsDouble
        precision = self.parameterAsBool(parameters, self.PRECISION, context)
        steps.setCurrentStep(2)
        if method == ADAPTIVE:
            steps.pushInfo(self.tr("Adaptive adjustment: 3D points with DEM heights as "
                                   "observations"))
            settings = self.adaptive_settings(parameters, context)
            if settings.robust == "l1":
                self.warn_without_highspy(steps)

            def adjust(exclude):
                return adaptive_adjustment(problem, dem, settings, state,
                                           progress=self.progress_callback(steps),
                                           exclude=exclude)
        elif method == BUNDLE:
            steps.pushInfo(self.tr("3D bundle adjustment"))
            settings = BundleSettings(
                max_iterations=self.parameterAsInt(parameters, self.MAX_ITERATIONS, context),
                tol_point=d(parameters, self.TOL_PLANE, context),
                min_angle=d(parameters, self.MIN_ANGLE, context), precision=precision)

            def adjust(exclude):
                return bundle_adjustment(problem, dem, settings, state,
                                         progress=self.progress_callback(steps), exclude=exclude)
        else:
            steps.pushInfo(self.tr("Planar adjustment"))
            settings = PlanarSettings(
                max_iterations=self.parameterAsInt(parameters, self.MAX_ITERATIONS, context),
                tol_plane=d(parameters, self.TOL_PLANE, context),
                tol_height=d(parameters, self.TOL_HEIGHT, context),
                precision=precision and method == PLANAR)
            l1 = None
            if method == PLANAR_L1:
                self.warn_without_highspy(steps)
                l1 = self.l1_settings(parameters, context)

            def adjust(exclude):
                planar = planar_adjustment(problem, dem, settings, state,
                                           progress=self.progress_callback(steps, 0, 50),
                                           exclude=exclude)
                if l1 is None:
                    return planar
                steps.pushInfo(self.tr("L1 refinement"))
                return l1_refinement(problem, dem, planar.state, l1,
                                     progress=self.progress_callback(steps, 50, 50),
                                     exclude=exclude)
        with self.stage("adjustment"):
            if self.parameterAsBool(parameters, self.REMOVE_BLUNDERS, context):
                result = self.run_core(remove_blunders, problem, adjust)
            else:
                result = self.run_core(adjust, None)
        result = result.with_warnings(first=domain_warnings)
        steps.setCurrentStep(4)
        with self.stage("writing the outputs"):
            out = self.write_outputs(parameters, context, feedback, problem, result)
        self.push_timings(feedback)
        return out

    def warn_without_highspy(self, feedback):
        if not highspy_available():
            feedback.pushWarning(self.tr(
                "highspy is not installed: the L1 programs are solved with rpcblock's own "
                "interior point method (HiGHS is the reference at small sizes). Install "
                "highspy into QGIS's Python (see the README)."))
