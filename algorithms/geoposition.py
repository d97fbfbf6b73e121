"""rpcblock:geoposition — the end-to-end run: ray tracing, then the planar
adjustment, planar + L1 refinement (default) or the 3D bundle adjustment."""

from qgis.core import (QgsProcessingException, QgsProcessingMultiStepFeedback,
                       QgsProcessingParameterBoolean, QgsProcessingParameterEnum,
                       QgsProcessingParameterNumber)

from ..core.blunders import remove_blunders
from ..core.bundle import BundleSettings, bundle_adjustment
from ..core.l1 import L1Settings, l1_refinement
from ..core.lp import highspy_available
from ..core.planar import PlanarSettings, initial_state, planar_adjustment
from .adjustment import AdjustmentAlgorithm
from .compat import FLAG_ADVANCED, NUMBER_DOUBLE

METHODS = ["planar", "planar + L1", "bundle"]


class GeopositionAlgorithm(AdjustmentAlgorithm):
    NAME = "geoposition"
    GROUP_ID = "adjustment"
    METHOD = "METHOD"
    L1_BOUND_PLANE = "L1_BOUND_PLANE"
    L1_BOUND_HEIGHT = "L1_BOUND_HEIGHT"
    L1_BOUND_BIAS = "L1_BOUND_BIAS"
    MIN_ANGLE = "MIN_ANGLE"
    REMOVE_BLUNDERS = "REMOVE_BLUNDERS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Geo-position an image block")

    def tags(self):
        return self.tr("block adjustment,bundle adjustment,weak convergence,rpc,gcp,tie points,"
                       "l1,highs,accuracy").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Adjusts the RPC biases of a block of satellite images with tie points and GCPs.\n\n"
            "METHOD planar: per image an affine bias correction in image space; unknowns are the "
            "six parameters per image and the planimetric coordinates of the points, whose "
            "heights are re-read from the DEM after every iteration (the method for nearly "
            "parallel images). planar + L1 (default): then refines biases and 3D points by "
            "minimising the sum of absolute weighted residuals (linear programs solved with "
            "HiGHS), with each point's DEM height as an observation and a DEM offset estimated "
            "from the GCP heights (6 GCPs or more); a least-squares polish on the measurements "
            "L1 did not flag follows. bundle: conventional 3D least squares for well-converging "
            "blocks; it stops with a message on weak geometry.\n\n"
            "Check points are adjusted like tie points; their differences to the surveyed "
            "coordinates are reported in UTM metres (RMS_X, RMS_Y, RMS_PLANE, RMS_Z). Outputs: "
            "adjusted points (PointZ, EPSG:4326, Z above the WGS84 ellipsoid), image parameters "
            "e0..f2 in pixels and pixels per pixel for coordinates in the RPC convention, and "
            "residuals per measurement with blunder flags (standardised residual above 4).")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_image_parameters()
        self.add_measurement_parameters()
        self.add_point_layers()
        self.add_dem_parameters()
        self.addParameter(QgsProcessingParameterEnum(
            self.METHOD, self.tr("Method"), options=[self.tr("Planar"), self.tr("Planar + L1"),
                                                     self.tr("3D bundle adjustment")],
            defaultValue=1))
        self.add_model_parameters()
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
                (self.L1_BOUND_BIAS, "L1: initial bound of bias corrections (pixels)", 2.0),
                (self.MIN_ANGLE, "Bundle: smallest acceptable intersection angle (degrees)", 5.0)):
            p = QgsProcessingParameterNumber(key, self.tr(label), type=NUMBER_DOUBLE,
                                             defaultValue=default, minValue=0.0)
            p.setFlags(p.flags() | FLAG_ADVANCED)
            self.addParameter(p)
        self.add_outputs()

    def l1_settings(self, parameters, context):
        d = self.parameterAsDouble
        return L1Settings(
            max_iterations=self.parameterAsInt(parameters, self.MAX_ITERATIONS, context),
            bound_plane=d(parameters, self.L1_BOUND_PLANE, context),
            bound_height=d(parameters, self.L1_BOUND_HEIGHT, context),
            bound_bias=d(parameters, self.L1_BOUND_BIAS, context),
            tol_plane=d(parameters, self.TOL_PLANE, context),
            tol_height=d(parameters, self.TOL_HEIGHT, context),
            precision=self.parameterAsBool(parameters, self.PRECISION, context))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS API)
        method = self.parameterAsEnum(parameters, self.METHOD, context)
        steps = QgsProcessingMultiStepFeedback(4, feedback)
        problem, dem = self.read_problem(parameters, context, feedback)
        steps.setCurrentStep(1)
        steps.pushInfo(self.tr("Ray tracing onto the DEM"))
        state, est = self.run_core(initial_state, problem, dem)
        domain_warnings = self.report_domain(problem, est, steps)
        if steps.isCanceled():
            raise QgsProcessingException(self.tr("Cancelled."))
        d = self.parameterAsDouble
        precision = self.parameterAsBool(parameters, self.PRECISION, context)
        steps.setCurrentStep(2)
        if method == 2:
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
                precision=precision and method == 0)
            l1 = None
            if method == 1:
                if not highspy_available():
                    steps.pushWarning(self.tr(
                        "highspy is not installed: the L1 programs are solved with "
                        "rpcblock's own interior point method (HiGHS is the reference at "
                        "small sizes). Install highspy into QGIS's Python (see the README)."))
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
        if self.parameterAsBool(parameters, self.REMOVE_BLUNDERS, context):
            result = self.run_core(remove_blunders, problem, adjust)
        else:
            result = self.run_core(adjust, None)
        result.warnings = domain_warnings + list(result.warnings)
        steps.setCurrentStep(4)
        return self.write_outputs(parameters, context, feedback, problem, result)
