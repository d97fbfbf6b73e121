"""rpcblock:planaradjustment, rpcblock:l1refinement, rpcblock:bundleadjustment and
rpcblock:adaptiveadjustment: the estimators of rpcblock:geoposition as separate
steps for the modeler.

Each is geoposition with one method: no METHOD parameter and that method's
options alone (``adjustment_params.METHOD_OPTIONS``), in a group of its own
("steps") so that Geo-position and the models lead the main group."""

from dataclasses import replace

import numpy as np
from qgis.core import (QgsCoordinateTransform, QgsProcessingException,
                       QgsProcessingParameterFeatureSource)

from ..core.adjust.l1 import l1_refinement
from ..core.adjust.start import initial_state
from ..core.data.block import from_pixel_params
from .adjustment_inputs import l1_settings, read_block, report_domain
from .adjustment_outputs import write_outputs
from .adjustment_params import ADAPTIVE, BUNDLE, PLANAR, PLANAR_L1
from .compat import SOURCE_VECTOR_ANY, SOURCE_VECTOR_POINT
from .corecall import progress_callback, run_core
from .geoposition import GeopositionAlgorithm, with_bias_choice
from .layers import wgs84


class PlanarAlgorithm(GeopositionAlgorithm):
    NAME = "planaradjustment"
    GROUP_ID = "steps"
    METHODS = (PLANAR,)

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Planar block adjustment")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Planar block adjustment: per image an affine (or shift, shift + drift) bias "
            "correction in image space; unknowns are the bias parameters and the planimetric "
            "coordinates of the points, whose heights are re-read from the DEM after every "
            "iteration, with the DEM slope in the linearisation. Stops when corrections and height "
            "changes are below the thresholds. Its adjusted points and image parameters are the "
            "start values of the L1 refinement in the graphical modeler.")


class AdaptiveAlgorithm(GeopositionAlgorithm):
    NAME = "adaptiveadjustment"
    GROUP_ID = "steps"
    METHODS = (ADAPTIVE,)

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Adaptive block adjustment (3D points, DEM heights as observations)")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Block adjustment for any geometry: nadir-only blocks, stereo pairs and mixed "
            "blocks. Every point has 3D coordinates and its DEM height is one more "
            "observation; the rays decide a point's height where they intersect well, the DEM "
            "where they do not. The bias model (Auto) is chosen by the GCPs' leave-one-out "
            "error, the sigmas are estimated from the data by variance component estimation, "
            "the DEM is corrected by the terms that predict left-out GCP heights best, blunders "
            "are found by Huber iterations and least squares runs on the accepted "
            "measurements; the DEM heights of points within the correlation length of the "
            "DEM's error weigh together like one for the image parameters, each also by its "
            "share in its point's height, each point keeping its own at full weight. The "
            "adjusted points say where "
            "each height came from (height_source: rays, dem or survey).")


class BundleAlgorithm(GeopositionAlgorithm):
    NAME = "bundleadjustment"
    GROUP_ID = "steps"
    METHODS = (BUNDLE,)

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("3D bundle adjustment")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Conventional 3D least-squares bundle adjustment (sparse Gauss-Newton) for "
            "well-converging blocks, e.g. forward + nadir + backward views. Points whose rays "
            "meet under less than the smallest acceptable angle (or that one image sees) are "
            "placed on the DEM and the run says how many; when fewer than 10 % of the points "
            "can be intersected it stops with a message that names the remedy (the adaptive "
            "method) instead of returning unobservable heights.")


class L1Algorithm(GeopositionAlgorithm):
    NAME = "l1refinement"
    GROUP_ID = "steps"
    METHODS = (PLANAR_L1,)
    START_POINTS = "START_POINTS"
    START_IMAGES = "START_IMAGES"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("L1 refinement")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "L1 refinement of bias parameters and 3D points: minimises the sum of absolute "
            "weighted residuals of the image measurements, of every point's DEM height (with a "
            "DEM offset estimated from 6 or more GCP heights) and of the GCP coordinates, by "
            "sequential linear programs solved with HiGHS inside a shrinking trust region; then "
            "every point is intersected by least squares with the L1 image parameters held, or "
            "(L1 polish) a least-squares planar adjustment runs on the measurements L1 did not "
            "flag. Start values: the "
            "adjusted points and image parameters of the planar block adjustment; without them "
            "the planar adjustment is run first.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        super().initAlgorithm(config)
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.START_POINTS, self.tr("Start points (from a planar adjustment)"),
            types=[SOURCE_VECTOR_POINT], optional=True))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.START_IMAGES, self.tr("Start image parameters (planar)"),
            types=[SOURCE_VECTOR_ANY], optional=True))

    def process(self, parameters, context, feedback):
        pts = self.parameterAsSource(parameters, self.START_POINTS, context)
        imgs = self.parameterAsSource(parameters, self.START_IMAGES, context)
        if pts is None and imgs is None:
            return super().process(parameters, context, feedback)
        block = read_block(self, parameters, context, feedback)
        problem = block.problem
        state, est = run_core(initial_state, problem, block.dem)
        domain_warnings = report_domain(problem, est)
        if pts is not None:
            _start_points(problem, state, pts, context)
        if imgs is not None:
            state.bias = from_pixel_params(problem, _start_image_parameters(problem, imgs))
        block, choice = with_bias_choice(block, state, feedback)
        problem = block.problem
        result = run_core(l1_refinement, problem, block.dem, state,
                          l1_settings(self, parameters, context),
                          progress=progress_callback(feedback))
        result = replace(result.with_warnings(first=domain_warnings), bias_choice=choice)
        return write_outputs(self, parameters, context, feedback, block, result)


def _start_points(problem, state, source, context):
    """Put the points of ``state`` where the start points ``source`` (of a
    planar adjustment) have them; points it lacks stay ray-traced."""
    xform = QgsCoordinateTransform(source.sourceCrs(), wgs84(), context.transformContext())
    index = {p: k for k, p in enumerate(problem.point_ids.tolist())}
    for f in source.getFeatures():
        k = index.get(str(f["point_id"]))
        if k is None:
            continue
        g = f.geometry().constGet()
        p = xform.transform(g.x(), g.y())
        state.lon[k], state.lat[k] = p.x(), p.y()
        state.h[k] = g.z() if g.is3D() else float(f["h"])


def _start_image_parameters(problem, source):
    """e0..f2 per image (pixels, pixels per pixel), shape (n_images, 6), of
    the start image parameters ``source``; zero for the images it lacks."""
    names = source.fields().names()
    need = ["image_id", "e0", "e1", "e2", "f0", "f1", "f2"]
    if not set(need) <= set(names):
        raise QgsProcessingException("START_IMAGES needs fields " + ", ".join(need))
    params = np.zeros((problem.n_images, 6))
    index = {i: j for j, i in enumerate(problem.image_ids)}
    for f in source.getFeatures():
        j = index.get(str(f["image_id"]))
        if j is not None:
            params[j] = [float(f[n]) for n in need[1:]]
    return params
