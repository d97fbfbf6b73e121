"""rpcblock:intersectionangles — mean intersection angle of every pair of
overlapping images (the seed paper's Table 1)."""

import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsFeature, QgsFeatureSink,
                       QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterFeatureSink)

from ..core.geometry.angles import intersection_angles
from . import inputs
from .base import RpcBlockAlgorithm
from .compat import WKB_NOGEOMETRY
from .corecall import progress_callback, run_core
from .i18n import tr
from .layers import add_feature, make_fields
from .outputs import output_sink
from .params import image_parameters, measurement_parameters

FIELDS = (("image_a", "str"), ("image_b", "str"), ("angle_deg", "float"), ("n_points", "int"))


class IntersectionAnglesAlgorithm(RpcBlockAlgorithm):
    NAME = "intersectionangles"
    GROUP_ID = "tools"
    OUTPUT = "OUTPUT"
    MIN_ANGLE = "MIN_ANGLE"
    MAX_ANGLE = "MAX_ANGLE"
    N_PAIRS = "N_PAIRS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Intersection angles between images")

    def tags(self):
        return self.tr("convergence,geometry,stereo,base to height").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "For every pair of images that share measured points: the mean angle (degrees) "
            "between their lines of sight at the common points, each line taken from the RPC at "
            "two heights (HEIGHT_OFF ± HEIGHT_SCALE/2) in ECEF. Small angles (below a few "
            "degrees) mean weak convergence: use the planar or planar + L1 method.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        self.add_parameters(measurement_parameters())
        self.addParameter(QgsProcessingParameterFeatureSink(self.OUTPUT, self.tr("Angles")))
        for key, label in ((self.MIN_ANGLE, "Smallest angle (degrees)"),
                           (self.MAX_ANGLE, "Largest angle (degrees)"),
                           (self.N_PAIRS, "Overlapping pairs")):
            self.addOutput(QgsProcessingOutputNumber(key, self.tr(label)))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        meas = inputs.measurements(self, parameters, context, feedback)
        table = run_core(intersection_angles, models, meas.point_id, meas.image_id,
                         meas.sample, meas.line, progress=progress_callback(feedback))
        fields = make_fields(FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT, context, fields,
                                 WKB_NOGEOMETRY, QgsCoordinateReferenceSystem())
        pairs = table.pairs()
        if not pairs:
            raise QgsProcessingException(no_pair_message(models, meas))
        for a, b, ang, n in pairs:
            f = QgsFeature(fields)
            f.setAttributes([a, b, float(ang), int(n)])
            add_feature(sink, f, tr("the intersection angles"), dest)
            feedback.pushInfo(f"{a} - {b}: {ang:.4f} degrees ({n} points)")
        angles = np.array([p[2] for p in pairs])
        finite = angles[np.isfinite(angles)]
        if finite.size < angles.size:
            feedback.pushWarning(self.tr(
                "{} of the {} pairs have no angle: the RPCs do not invert at their common "
                "points.").format(angles.size - finite.size, angles.size))
        return {self.OUTPUT: dest,
                self.MIN_ANGLE: float(finite.min()) if finite.size else None,
                self.MAX_ANGLE: float(finite.max()) if finite.size else None,
                self.N_PAIRS: len(pairs)}


def no_pair_message(models, meas):
    """Why no two of the images ``models`` (image id -> RPC) share a
    measured point of ``meas``: the measurements' images not among them, or
    points each seen in one image."""
    given = set(models)
    ids = np.asarray(meas.image_id).astype(str)
    known = np.isin(ids, sorted(given))
    other = sorted(set(ids[~known].tolist()))
    points = np.asarray(meas.point_id).astype(str)[known]
    n_images = {}
    for p, i in zip(points.tolist(), ids[known].tolist()):
        n_images.setdefault(p, set()).add(i)
    text = tr("No pair of images shares a measured point, so there is no intersection angle: "
              "of the {} measurements, {} are of the {} images given, on {} points each seen in "
              "one image.").format(ids.size, int(known.sum()), len(given), len(n_images))
    if other:
        text += tr(" The measurements name {} image(s) not given: {} (image ids are the "
                   "image files' base names; given: {}).").format(
                       len(other), ", ".join(other[:5]), ", ".join(sorted(given)[:5]))
    return text + tr(" Give the images the points were measured in, and points measured in "
                     "two images or more.")
