"""rpcblock:geoposition — the end-to-end run: ray tracing, then the adaptive
adjustment (default), the planar adjustment, planar + L1 refinement or the 3D
bundle adjustment."""

from dataclasses import replace

from qgis.core import QgsProcessingException, QgsProcessingMultiStepFeedback

from ..core.adjust.adaptive import Robust, adaptive_adjustment
from ..core.adjust.bias_choice import choose_bias_model, quick_fit
from ..core.adjust.blunders import remove_blunders
from ..core.adjust.bundle import bundle_adjustment
from ..core.adjust.l1 import l1_refinement
from ..core.adjust.lp import highspy_available
from ..core.adjust.planar import planar_adjustment
from ..core.adjust.start import initial_state
from .adjustment_inputs import (adaptive_settings, bundle_settings, l1_settings,
                                planar_settings, read_block, report_domain)
from .adjustment_outputs import write_outputs
from .adjustment_params import (ADAPTIVE, ALL_METHODS, BUNDLE, METHOD, OUTPUT_RPC_FOLDER,
                                PLANAR, PLANAR_L1, REMOVE_BLUNDERS, dem_unit_parameters,
                                method_parameters,
                                model_parameters, output_parameters, point_layer_parameters,
                                result_outputs)
from .base import RpcBlockAlgorithm
from .corecall import Stages, progress_callback, run_core
from .i18n import tr
from .params import dem_parameters, image_parameters, measurement_parameters


class GeopositionAlgorithm(RpcBlockAlgorithm):
    """The block adjustment with any of ``METHODS`` (METHOD indices); with
    one method there is no METHOD parameter, and the dialog shows the
    options of the methods offered alone (``adjustment_params.METHOD_OPTIONS``)."""

    NAME = "geoposition"
    GROUP_ID = "adjustment"
    METHODS = ALL_METHODS
    RPC_FOLDERS = (OUTPUT_RPC_FOLDER,)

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
            "not. The bias model (Auto, the default) is the simplest one unless a richer one "
            "predicts left-out GCPs clearly better (by more than one standard error); the log "
            "and the report say which and why. The sigmas of the tie-point "
            "and GCP measurements, of the DEM, of the linear bias terms and of the shifts are "
            "estimated from the data (the values given are the start); a sigma that reaches "
            "its limit is named in a warning. With 3 GCPs or more the DEM is corrected by the "
            "terms (offset, tilt) that predict left-out GCP heights best; where the rays see "
            "heights, its offset is taken from the GCPs and the rays together. Blunders are found by "
            "Huber iterations, then least squares runs on the accepted measurements. A DEM's "
            "errors are correlated: the DEM heights of points within the correlation length "
            "of its error (measured where the rays see heights, else 2 km) weigh together like "
            "one for the image parameters, each also by its share in its point's height, and "
            "each point takes its own DEM height at full weight. The adjusted points say where "
            "each height came from (height_source, dem_share).\n\n"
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
            "placed on the DEM, and those it does not cover cannot be located and are not "
            "scored (status 'not located'); DEM holes are interpolated; a block in parts that "
            "share no point gets the check RMS per part. Each case is a warning with counts "
            "and the first ids, a 'status' in the residuals and points, and a line of the "
            "report's Data section; the Strict option stops on them instead. Without GCPs the "
            "block keeps the vendor RPCs' absolute position (free network).\n\n"
            "Heights: GCP heights in feet or above a geoid against the DEM stop the run with "
            "the option to set: the GCP and check point height unit, the DEM height unit, "
            "'GCP and check point heights are referenced to', 'DEM heights are referenced "
            "to'.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        for group in (image_parameters(), measurement_parameters(), point_layer_parameters(),
                      dem_parameters(), dem_unit_parameters(), model_parameters(),
                      method_parameters(self.METHODS),
                      output_parameters()):
            self.add_parameters(group)
        for output in result_outputs():
            self.addOutput(output)

    def method(self, parameters, context):
        """The METHOD index of a run."""
        if len(self.METHODS) == 1:
            return self.METHODS[0]
        return self.parameterAsEnum(parameters, METHOD, context)

    def process(self, parameters, context, feedback):
        method = self.method(parameters, context)
        stages = Stages()
        steps = QgsProcessingMultiStepFeedback(4, feedback)
        block = read_block(self, parameters, context, feedback, stages)
        steps.setCurrentStep(1)
        steps.pushInfo(tr("Ray tracing onto the DEM"))
        with stages("ray tracing"):
            state, est = run_core(initial_state, block.problem, block.dem,
                                  progress=progress_callback(steps))
        domain_warnings = report_domain(block.problem, est)
        if steps.isCanceled():
            raise QgsProcessingException(tr("Cancelled."))
        steps.setCurrentStep(2)
        choice = None
        if method != ADAPTIVE:
            # The adaptive method chooses within its own run (after its DEM
            # correction); the others take the same choice here.
            with stages("choosing the bias model"):
                block, choice = with_bias_choice(block, state, steps)
        adjust = ADJUSTERS[method](self, parameters, context, steps, block, state)
        with stages("adjustment"):
            if self.parameterAsBool(parameters, REMOVE_BLUNDERS, context):
                result = run_core(remove_blunders, block.problem, adjust)
            else:
                result = run_core(adjust, None)
        result = result.with_warnings(first=domain_warnings)
        if choice is not None:
            result = replace(result, bias_choice=choice)
        elif result.bias_choice is not None:
            block = replace(block, problem=replace(block.problem,
                                                   bias_model=result.bias_choice.model))
            steps.pushInfo(tr("Bias model: {}").format(result.bias_choice.reason))
        steps.setCurrentStep(4)
        with stages("writing the outputs"):
            out = write_outputs(self, parameters, context, feedback, block, result)
        stages.report(feedback)
        return out


def with_bias_choice(block, state, feedback):
    """``block`` with the bias model chosen from the data when BIAS_MODEL is
    Auto (:func:`bias_choice.choose_bias_model`, from the start ``state``),
    the reason told to ``feedback``, and the choice (None when the model was
    given)."""
    if not block.auto_bias:
        return block, None
    choice = run_core(choose_bias_model, block.problem, quick_fit(block.dem, state))
    feedback.pushInfo(tr("Bias model: {}").format(choice.reason))
    return replace(block, problem=replace(block.problem, bias_model=choice.model)), choice


# The adjustment of each method: adjust(exclude) runs it from the ray-traced
# ``state``, leaving out the measurements ``exclude`` names (the blunder
# removal calls it again with more of them).

def _adaptive(alg, parameters, context, steps, block, state):
    steps.pushInfo(tr("Adaptive adjustment: 3D points with DEM heights as observations"))
    settings = adaptive_settings(alg, parameters, context)
    if settings.robust is Robust.L1:
        warn_without_highspy(steps)

    def adjust(exclude):
        return adaptive_adjustment(block.problem, block.dem, settings, state,
                                   progress=progress_callback(steps), exclude=exclude)
    return adjust


def _bundle(alg, parameters, context, steps, block, state):
    steps.pushInfo(tr("3D bundle adjustment"))
    settings = bundle_settings(alg, parameters, context)

    def adjust(exclude):
        return bundle_adjustment(block.problem, block.dem, settings, state,
                                 progress=progress_callback(steps), exclude=exclude)
    return adjust


def _planar(alg, parameters, context, steps, block, state, l1=None):
    """The planar adjustment, then the L1 refinement with ``l1`` settings."""
    steps.pushInfo(tr("Planar adjustment"))
    settings = planar_settings(alg, parameters, context, precision=l1 is None)

    def adjust(exclude):
        planar = planar_adjustment(block.problem, block.dem, settings, state,
                                   progress=progress_callback(steps, 0, 50), exclude=exclude)
        if l1 is None:
            return planar
        steps.pushInfo(tr("L1 refinement"))
        return l1_refinement(block.problem, block.dem, planar.state, l1,
                             progress=progress_callback(steps, 50, 50), exclude=exclude)
    return adjust


def _planar_l1(alg, parameters, context, steps, block, state):
    adjust = _planar(alg, parameters, context, steps, block, state,
                     l1=l1_settings(alg, parameters, context))
    warn_without_highspy(steps)
    return adjust


ADJUSTERS = {PLANAR: _planar, PLANAR_L1: _planar_l1, BUNDLE: _bundle, ADAPTIVE: _adaptive}


def warn_without_highspy(feedback):
    """Say that the L1 programs run without HiGHS when highspy is missing."""
    if not highspy_available():
        feedback.pushWarning(tr(
            "highspy is not installed: the L1 programs are solved with rpcblock's own "
            "interior point method (HiGHS is the reference at small sizes). Install "
            "highspy into QGIS's Python (see the README)."))
