"""rpcblock:referencegcps — ground control points matched from a reference
orthoimage, heights from the DEM."""

from qgis.core import (QgsCoordinateReferenceSystem, QgsFeature, QgsFeatureSink,
                       QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterFeatureSink, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterNumber)

from ..core.matching.reference import ReferenceSettings, match_reference
from . import inputs
from .base import RpcBlockAlgorithm
from .compat import NUMBER_DOUBLE, NUMBER_INTEGER, SOURCE_VECTOR_ANY, WKB_NOGEOMETRY, WKB_POINTZ
from .corecall import progress_callback, run_core
from .layers import add_feature, make_fields, point_feature, read_measurements, wgs84
from .matchtiepoints import MEASUREMENT_FIELDS
from .outputs import output_sink
from .params import RasterFile, advanced, dem_parameters, image_parameters

#: The GCP layer's fields; geoposition reads sigma_plane, sigma_height and
#: source (``reference``) when a GCP layer has them.
GCP_FIELDS = (("point_id", "str"), ("lon", "float"), ("lat", "float"), ("height", "float"),
              ("score", "float"), ("sigma_plane", "float"), ("sigma_height", "float"),
              ("n_images", "int"), ("source", "str"))


class ReferenceGcpsAlgorithm(RpcBlockAlgorithm):
    NAME = "referencegcps"
    GROUP_ID = "tiepoints"
    REFERENCE = "REFERENCE"
    REFERENCE_BAND = "REFERENCE_BAND"
    REFERENCE_ACCURACY = "REFERENCE_ACCURACY"
    DEM_SIGMA = "DEM_SIGMA"
    MAX_SHIFT_M = "MAX_SHIFT_M"
    POINTS_PER_IMAGE = "POINTS_PER_IMAGE"
    MIN_SCORE = "MIN_SCORE"
    TIE_MEASUREMENTS = "TIE_MEASUREMENTS"
    OUTPUT_GCPS = "OUTPUT_GCPS"
    OUTPUT_MEASUREMENTS = "OUTPUT_MEASUREMENTS"
    N_GCPS = "N_GCPS"
    N_MEASUREMENTS = "N_MEASUREMENTS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Ground control from a reference image")

    def tags(self):
        return self.tr("gcp,ground control,reference,orthoimage,orthophoto,sentinel,matching,"
                       "correlation,dem,rpc").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Derives ground control points from a georeferenced reference raster of the area "
            "(an orthophoto, a Sentinel-2 band, an earlier orthorectified scene: any CRS, any "
            "resolution, any radiometry; one band) and the DEM, for blocks without a survey. "
            "A grid of nodes over the images' footprints on the reference (about Points per "
            "image per image) is matched in every image that sees it: around each node the "
            "image is resampled into the reference's geometry through its RPC and the DEM at "
            "the coarser of the two GSDs, and the normalised cross-correlation of the two "
            "patches' gradients (which offsets, gains and most seasonal differences leave "
            "alone) is searched within the search radius (the vendor's absolute error). Per "
            "image the matches must follow one affine image bias, each allowed to slide along "
            "the direction in which a DEM height error of up to 30 m moves it; a second "
            "correlation refines them to sub-pixel.\n\n"
            "Outputs: the GCPs (PointZ in EPSG:4326; lon, lat from the reference; height "
            "and Z from the DEM, metres above the WGS84 ellipsoid; score: the best "
            "correlation; sigma_plane: the "
            "reference's GSD combined with its stated accuracy; sigma_height: the DEM's "
            "sigma; source: reference) and their image measurements (point_id, image_id, "
            "sample, line in the RPC pixel convention, score), with the rows of Tie point "
            "measurements appended when given. Give both to Geoposition as GCPs and "
            "Measurements: it weights each reference GCP's plane position with its own sigma "
            "and lists them as 'reference'. Their heights are the DEM's, not a survey: the "
            "adaptive method observes them as it does every point's DEM height (with the "
            "DEM's estimated sigma), so the block's heights stay on the DEM's datum; the "
            "other methods keep them at their DEM height (weighted with sigma_height where "
            "they estimate heights). Needs OpenCV (python3-opencv on Debian).")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.add_parameters(image_parameters())
        ref = RasterFile(self.REFERENCE, self.tr("Reference orthoimage"))
        ref.setHelp(self.tr("A georeferenced raster of the images' ground in any CRS and at "
                            "any resolution (orthophoto, Sentinel-2, an orthorectified "
                            "scene). Its positions are taken as true: its GSD and stated "
                            "accuracy become the GCPs' plane sigma."))
        self.addParameter(ref)
        self.add_parameters(dem_parameters())
        for key, label, default, kind, lo, hi, help_text, adv in (
                (self.MAX_SHIFT_M, "Search radius around the RPC prediction (metres)", 50.0,
                 NUMBER_DOUBLE, 1.0, 5000.0,
                 "The vendor's absolute error on the ground: how far from where the RPC "
                 "and the DEM put a reference point its image may show it.", False),
                (self.POINTS_PER_IMAGE, "Points per image (grid nodes)", 100, NUMBER_INTEGER,
                 4, 100000, "About this many grid nodes fall in each image.", False),
                (self.DEM_SIGMA, "DEM height sigma (metres)", 5.0, NUMBER_DOUBLE, 0.01,
                 1000.0, "The GCPs' height sigma: the DEM's accuracy.", False),
                (self.REFERENCE_ACCURACY, "Reference plane accuracy (metres, one sigma)", 0.0,
                 NUMBER_DOUBLE, 0.0, 1000.0,
                 "The reference's stated accuracy; the GCPs' plane sigma is its root sum of "
                 "squares with the reference's GSD.", True),
                (self.REFERENCE_BAND, "Reference band", 1, NUMBER_INTEGER, 1, 10000,
                 "The band of the reference that is matched.", True),
                (self.MIN_SCORE, "Smallest gradient correlation accepted", 0.4, NUMBER_DOUBLE,
                 0.01, 0.99, "Matches whose correlation peak is lower are not kept.", True)):
            p = QgsProcessingParameterNumber(key, self.tr(label), type=kind, defaultValue=default,
                                             minValue=lo, maxValue=hi)
            p.setHelp(self.tr(help_text))
            self.addParameter(advanced(p) if adv else p)
        tie = QgsProcessingParameterFeatureSource(
            self.TIE_MEASUREMENTS, self.tr("Tie point measurements to append"),
            types=[SOURCE_VECTOR_ANY], optional=True)
        tie.setHelp(self.tr("A measurement table (e.g. Match tie points' output: point_id, "
                            "image_id, sample, line in the RPC convention) whose rows are "
                            "written after the reference GCPs' measurements, so that one "
                            "table goes to Geoposition."))
        self.addParameter(tie)
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_GCPS, self.tr("Reference GCPs")))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_MEASUREMENTS, self.tr("Image measurements")))
        self.addOutput(QgsProcessingOutputNumber(self.N_GCPS, self.tr("Reference GCPs")))
        self.addOutput(QgsProcessingOutputNumber(self.N_MEASUREMENTS, self.tr("Measurements")))

    def process(self, parameters, context, feedback):
        models = inputs.images(self, parameters, context, feedback)
        dem = inputs.dem(self, parameters, context)
        reference = inputs.raster_source(self, parameters, self.REFERENCE, context)
        if not reference:
            raise QgsProcessingException(self.tr("No reference orthoimage given (REFERENCE)."))
        tie = None
        if parameters.get(self.TIE_MEASUREMENTS) not in (None, ""):
            source = self.parameterAsSource(parameters, self.TIE_MEASUREMENTS, context)
            tie = read_measurements(source, "point_id", "image_id", "sample", "line",
                                    feedback=feedback, allow_duplicates=True)
        settings = run_core(
            ReferenceSettings,
            max_shift_m=self.parameterAsDouble(parameters, self.MAX_SHIFT_M, context),
            points_per_image=self.parameterAsInt(parameters, self.POINTS_PER_IMAGE, context),
            min_score=self.parameterAsDouble(parameters, self.MIN_SCORE, context),
            reference_accuracy_m=self.parameterAsDouble(parameters, self.REFERENCE_ACCURACY,
                                                        context),
            dem_sigma_m=self.parameterAsDouble(parameters, self.DEM_SIGMA, context))
        sources = {i: m.source for i, m in models.items()}
        gcps = run_core(match_reference, models, sources, reference, dem, settings,
                        band=self.parameterAsInt(parameters, self.REFERENCE_BAND, context),
                        progress=progress_callback(feedback, 0, 90))
        feedback.pushInfo(self.tr("Reference GSD {:.2f} m").format(gcps.reference_gsd))
        for r in gcps.reports:
            feedback.pushInfo(self.tr(
                "{}: GSD {:.2f} m, matched at {:.2f} m; {} cells, {} on reference nodata, "
                "{} without a match, {} matches, {} kept ({} with inverted contrast)").format(
                    r.image_id, r.gsd_image, r.gsd_work, r.cells, r.nodata, r.no_match,
                    r.candidates, r.kept, r.inverted))
        for w in gcps.warnings:
            feedback.pushWarning(w)
        if tie is not None:
            clash = sorted(set(tie.point_id.tolist()) & set(gcps.point_id.tolist()))
            if clash:
                raise QgsProcessingException(self.tr(
                    "{}: point id '{}' is also a reference GCP's id; rename the tie points."
                ).format(self.TIE_MEASUREMENTS, clash[0]))
        gcp_dest = self._write_gcps(parameters, context, gcps)
        fields = make_fields(MEASUREMENT_FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT_MEASUREMENTS, context, fields,
                                 WKB_NOGEOMETRY, QgsCoordinateReferenceSystem())
        rows = list(zip(gcps.meas_point_id.tolist(), gcps.meas_image_id.tolist(),
                        gcps.sample.tolist(), gcps.line.tolist(), gcps.meas_score.tolist()))
        if tie is not None:
            rows += [(p, i, s, l, None) for p, i, s, l in zip(
                tie.point_id.tolist(), tie.image_id.tolist(), tie.sample.tolist(),
                tie.line.tolist())]
        for row in rows:
            f = QgsFeature(fields)
            f.setAttributes([str(row[0]), str(row[1]), float(row[2]), float(row[3]),
                             None if row[4] is None else float(row[4])])
            add_feature(sink, f, self.tr("the reference GCPs' measurements"), dest)
        del sink
        if feedback.isCanceled():
            raise QgsProcessingException(self.tr("Cancelled."))
        feedback.setProgress(100)
        return {self.OUTPUT_GCPS: gcp_dest, self.OUTPUT_MEASUREMENTS: dest,
                self.N_GCPS: int(gcps.point_id.size), self.N_MEASUREMENTS: len(rows)}

    def _write_gcps(self, parameters, context, gcps):
        """Write OUTPUT_GCPS; returns its destination."""
        fields = make_fields(GCP_FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT_GCPS, context, fields,
                                 WKB_POINTZ, wgs84())
        for k, pid in enumerate(gcps.point_id.tolist()):
            lon, lat, h = float(gcps.lon[k]), float(gcps.lat[k]), float(gcps.h[k])
            add_feature(sink, point_feature(fields, lon, lat, h, [
                pid, lon, lat, h, float(gcps.score[k]), float(gcps.sigma_plane[k]),
                float(gcps.sigma_height[k]), int(gcps.n_images[k]), "reference"]),
                self.tr("the reference GCPs"), dest)
        del sink
        return dest
