"""rpcblock:planaradjustment, rpcblock:l1refinement, rpcblock:bundleadjustment and
rpcblock:adaptiveadjustment: the estimators of rpcblock:geoposition as separate
steps for the modeler."""

import numpy as np
from qgis.core import (QgsCoordinateTransform, QgsProcessingException,
                       QgsProcessingParameterFeatureSource)

from ..core.adjust.l1 import l1_refinement
from ..core.adjust.start import initial_state
from ..core.data.block import from_pixel_params
from .compat import SOURCE_VECTOR_ANY, SOURCE_VECTOR_POINT
from .geoposition import ADAPTIVE, BUNDLE, GeopositionAlgorithm
from .layers import wgs84


class _FixedMethod(GeopositionAlgorithm):
    """geoposition with the method fixed (no METHOD parameter), in a group of
    its own so that Geo-position and the models lead the main group."""

    GROUP_ID = "steps"
    FIXED = 0

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        super().initAlgorithm(config)
        self.removeParameter(self.METHOD)
        # Options of the other methods have no effect here: not shown.
        for name in self.OTHER_METHODS_OPTIONS.get(self.FIXED, ()):
            self.removeParameter(name)

    #: Per fixed method, the advanced options that belong to the others.
    OTHER_METHODS_OPTIONS = {
        0: ("L1_BOUND_PLANE", "L1_BOUND_HEIGHT", "L1_BOUND_BIAS", "L1_POLISH", "MIN_ANGLE",
            "ROBUST", "ESTIMATE_SIGMAS", "DEM_CORRECTION", "DEM_CLUSTER"),
        1: ("MIN_ANGLE", "ROBUST", "ESTIMATE_SIGMAS", "DEM_CORRECTION", "DEM_CLUSTER"),
        2: ("L1_BOUND_PLANE", "L1_BOUND_HEIGHT", "L1_BOUND_BIAS", "L1_POLISH", "ROBUST",
            "ESTIMATE_SIGMAS", "DEM_CORRECTION", "DEM_CLUSTER"),
        3: ("L1_BOUND_PLANE", "L1_BOUND_HEIGHT", "L1_BOUND_BIAS", "L1_POLISH", "MIN_ANGLE"),
    }

    def process(self, parameters, context, feedback):
        parameters = dict(parameters)
        parameters[self.METHOD] = self.FIXED
        return super().process(parameters, context, feedback)

    def parameterAsEnum(self, parameters, name, context):  # noqa: N802 (QGIS API)
        if name == self.METHOD:
            return self.FIXED
        return super().parameterAsEnum(parameters, name, context)


class PlanarAlgorithm(_FixedMethod):
    NAME = "planaradjustment"
    FIXED = 0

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


class AdaptiveAlgorithm(_FixedMethod):
    NAME = "adaptiveadjustment"
    FIXED = ADAPTIVE

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Adaptive block adjustment (3D points, DEM heights as observations)")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Block adjustment for any geometry: nadir-only blocks, stereo pairs and mixed "
            "blocks. Every point has 3D coordinates and its DEM height is one more "
            "observation; the rays decide a point's height where they intersect well, the DEM "
            "where they do not. The DEM sigma and the tie-point sigma are estimated from the "
            "data by variance component estimation, the DEM is corrected by a fit to the GCP "
            "heights as far as it is significant, blunders are found by Huber iterations and "
            "least squares runs on the accepted measurements; the DEM heights of points within "
            "2 km of each other weigh together like one for the image parameters (a DEM's errors "
            "are correlated over kilometres), each point keeping its own at full weight. The "
            "adjusted points say where "
            "each height came from (height_source: rays, dem or survey).")


class BundleAlgorithm(_FixedMethod):
    NAME = "bundleadjustment"
    FIXED = BUNDLE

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


class L1Algorithm(_FixedMethod):
    NAME = "l1refinement"
    FIXED = 1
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
        problem, dem = self.read_problem(parameters, context, feedback)
        state, est = self.run_core(initial_state, problem, dem)
        domain_warnings = self.report_domain(problem, est, feedback)
        if pts is not None:
            xform = QgsCoordinateTransform(pts.sourceCrs(), wgs84(), context.transformContext())
            index = {p: k for k, p in enumerate(problem.point_ids.tolist())}
            for f in pts.getFeatures():
                k = index.get(str(f["point_id"]))
                if k is None:
                    continue
                g = f.geometry().constGet()
                p = xform.transform(g.x(), g.y())
                state.lon[k], state.lat[k] = p.x(), p.y()
                state.h[k] = g.z() if g.is3D() else float(f["h"])
        if imgs is not None:
            names = imgs.fields().names()
            need = ["image_id", "e0", "e1", "e2", "f0", "f1", "f2"]
            if not set(need) <= set(names):
                raise QgsProcessingException("START_IMAGES needs fields " + ", ".join(need))
            params = np.zeros((problem.n_images, 6))
            index = {i: j for j, i in enumerate(problem.image_ids)}
            for f in imgs.getFeatures():
                j = index.get(str(f["image_id"]))
                if j is not None:
                    params[j] = [float(f[n]) for n in need[1:]]
            state.bias = from_pixel_params(problem, params)
        l1 = self.l1_settings(parameters, context)
        result = self.run_core(l1_refinement, problem, dem, state, l1,
                               progress=self.progress_callback(feedback))
        result = result.with_warnings(first=domain_warnings)
        return self.write_outputs(parameters, context, feedback, problem, result)
