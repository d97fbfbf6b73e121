"""rpcblock:matchtiepoints — tie points from the pixels of overlapping
images, guided by their RPCs and a DEM."""

import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsFeature, QgsFeatureSink,
                       QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterFeatureSink, QgsProcessingParameterNumber)

from ..core.matching.tiepoints import MatchSettings, match_block
from . import inputs
from .base import RpcBlockAlgorithm
from .compat import NUMBER_DOUBLE, NUMBER_INTEGER, WKB_NOGEOMETRY, WKB_POINTZ
from .corecall import progress_callback, run_core
from .layers import add_feature, make_fields, point_feature, wgs84
from .outputs import output_sink
from .params import dem_parameters, image_parameters

MEASUREMENT_FIELDS = (("point_id", "str"), ("image_id", "str"), ("sample", "float"),
                      ("line", "float"), ("score", "float"))
TRACK_FIELDS = (("point_id", "str"), ("n_images", "int"), ("lon", "float"), ("lat", "float"),
                ("h", "float"))


class MatchTiePointsAlgorithm(RpcBlockAlgorithm):
    NAME = "matchtiepoints"
    GROUP_ID = "tiepoints"
    MAX_BIAS_PX = "MAX_BIAS_PX"
    POINTS_PER_PAIR = "POINTS_PER_PAIR"
    MIN_TRACK = "MIN_TRACK"
    OUTPUT_MEASUREMENTS = "OUTPUT_MEASUREMENTS"
    OUTPUT_TIE_POINTS = "OUTPUT_TIE_POINTS"
    N_POINTS = "N_POINTS"
    N_MEASUREMENTS = "N_MEASUREMENTS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Match tie points")

    def tags(self):
        return self.tr("tie points,matching,sift,opencv,homologous points,rpc").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Finds tie points in the pixels of overlapping images with RPCs. The pairs come from "
            "the images' footprints on the DEM. In a grid of cells over each pair's overlap "
            "(about Points per pair cells) OpenCV's SIFT features of the coarser image are "
            "predicted in the other through the RPCs and the DEM and searched for within the "
            "search radius (the vendor's bias), in the other image resampled to the first's "
            "geometry; a match passes the ratio test, is mutual, "
            "agrees with the pair's affine bias (RANSAC; a match may lie off it along the "
            "direction in which a DEM height error of up to 30 m moves it, the parallax of a "
            "stereo pair) and is refined to sub-pixel by "
            "normalised cross-correlation. Matches of several pairs that share a feature "
            "become one multi-image point.\n\n"
            "Outputs: the measurement table of the block adjustment (point_id, image_id, "
            "sample, line in the RPC pixel convention: centre of the first pixel = (0, 0); "
            "score: the correlation) and the tie points on the ground with their number of "
            "images, to see the coverage. Needs OpenCV (python3-opencv on Debian).")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        self.add_parameters(dem_parameters())
        for key, label, default, kind, lo in (
                (self.MAX_BIAS_PX, "Search radius around the RPC prediction (pixels)", 50.0,
                 NUMBER_DOUBLE, 1.0),
                (self.POINTS_PER_PAIR, "Points per pair (one grid cell each)", 300,
                 NUMBER_INTEGER, 4),
                (self.MIN_TRACK, "Images a tie point needs", 2, NUMBER_INTEGER, 2)):
            self.addParameter(QgsProcessingParameterNumber(
                key, self.tr(label), type=kind, defaultValue=default, minValue=lo,
                maxValue=100000))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_MEASUREMENTS, self.tr("Image measurements")))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_TIE_POINTS, self.tr("Tie points on the ground"), optional=True))
        self.addOutput(QgsProcessingOutputNumber(self.N_POINTS, self.tr("Tie points")))
        self.addOutput(QgsProcessingOutputNumber(self.N_MEASUREMENTS, self.tr("Measurements")))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        dem = inputs.dem(self, parameters, context, models)
        if dem.range_note:
            feedback.pushInfo(dem.range_note)
        settings = MatchSettings(
            max_bias_px=self.parameterAsDouble(parameters, self.MAX_BIAS_PX, context),
            points_per_pair=self.parameterAsInt(parameters, self.POINTS_PER_PAIR, context),
            min_track=self.parameterAsInt(parameters, self.MIN_TRACK, context))
        sources = {i: m.source for i, m in models.items()}
        imp, score, reports = run_core(match_block, models, sources, dem, settings,
                                       progress=progress_callback(feedback, 0, 90))
        for r in reports:
            feedback.pushInfo(self.tr(
                "{} - {}: {} cells, {} candidate matches, {} kept; SIFT over {:.2f} megapixels, "
                "{} cell(s) read in a wider window, {} without texture").format(
                r.first, r.second, r.cells, r.candidates, r.kept, r.detected_px / 1e6, r.wider,
                r.textureless))
        flat = [r for r in reports if r.textureless]
        if flat:
            feedback.pushWarning(self.tr(
                "{} of {} cells had no texture even in their largest window, in {} pair(s) "
                "(first: {}): they have no tie point; check these images' overlap (clouds, water, "
                "nodata).").format(
                sum(r.textureless for r in flat), sum(r.cells for r in reports), len(flat),
                ", ".join(f"{r.first} - {r.second}" for r in flat[:3])))
        for note in imp.notes:
            feedback.pushWarning(note)
        hist = imp.track_lengths
        feedback.pushInfo(self.tr("Tie points by number of images: {}").format(
            ", ".join(f"{n}: {int(c)}" for n, c in enumerate(hist) if c)))
        fields = make_fields(MEASUREMENT_FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT_MEASUREMENTS, context, fields,
                                 WKB_NOGEOMETRY, QgsCoordinateReferenceSystem())
        for k in range(imp.point_id.size):
            f = QgsFeature(fields)
            f.setAttributes([str(imp.point_id[k]), str(imp.image_id[k]), float(imp.sample[k]),
                             float(imp.line[k]), float(score[k])])
            add_feature(sink, f, self.tr("the tie-point measurements"), dest)
        del sink
        out = {self.OUTPUT_MEASUREMENTS: dest, self.N_MEASUREMENTS: int(imp.point_id.size),
               self.N_POINTS: int(sum(hist))}
        if parameters.get(self.OUTPUT_TIE_POINTS) is not None:
            from ..core.geometry.raytrace import trace_points
            est = run_core(trace_points, models, imp.point_id, imp.image_id, imp.sample,
                           imp.line, dem)
            fields = make_fields(TRACK_FIELDS)
            sink, tdest = output_sink(self, parameters, self.OUTPUT_TIE_POINTS, context,
                                      fields, WKB_POINTZ, wgs84())
            n_img = dict(zip(*np.unique(imp.point_id, return_counts=True)))
            for k, pid in enumerate(est.point_id.tolist()):
                add_feature(sink, point_feature(fields, est.lon[k], est.lat[k], est.h[k], [
                    pid, int(n_img[pid]), float(est.lon[k]), float(est.lat[k]),
                    float(est.h[k])]), self.tr("the tie points on the ground"), tdest)
            del sink
            out[self.OUTPUT_TIE_POINTS] = tdest
        if feedback.isCanceled():
            raise QgsProcessingException(self.tr("Cancelled."))
        feedback.setProgress(100)
        return out
