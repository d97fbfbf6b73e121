"""rpcblock:importmeasurements — measurement tables of other tools (MicMac
MMVII multiple points, OTB homologous points, match lists) as rpcblock's
measurement table."""

import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsFeature, QgsFeatureSink,
                       QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterMultipleLayers, QgsProcessingParameterString)

from ..core.data.importers import link_pairs, pair_of_file, read_multiple_points, read_pairs
from ..core.geometry.rpc import PixelConvention, to_rpc_pixels
from .base import RpcBlockAlgorithm
from .compat import SOURCE_FILE, WKB_NOGEOMETRY
from .corecall import run_core
from .i18n import tr
from .layers import add_feature, make_fields
from .outputs import output_sink
from .params import PIXEL_HELP, advanced

FORMATS = ["multiple points", "otb pairs", "match list"]
#: Pixel convention of each format's files: MMVII writes pixel centres at
#: integer coordinates; OTB writes physical coordinates, which for an image
#: without a geotransform put the first pixel's centre at (0.5, 0.5).
FORMAT_CONVENTION = [PixelConvention.CENTER, PixelConvention.CORNER, PixelConvention.CENTER]
FIELDS = (("point_id", "str"), ("image_id", "str"), ("sample", "float"), ("line", "float"))


class ImportMeasurementsAlgorithm(RpcBlockAlgorithm):
    NAME = "importmeasurements"
    GROUP_ID = "tools"
    FORMAT = "FORMAT"
    FILES = "FILES"
    FIRST_IMAGE = "FIRST_IMAGE"
    SECOND_IMAGE = "SECOND_IMAGE"
    CONVENTION = "CONVENTION"
    OUTPUT = "OUTPUT"
    N_MEASUREMENTS = "N_MEASUREMENTS"
    N_POINTS = "N_POINTS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Import image measurements")

    def tags(self):
        return self.tr("tie points,micmac,mmvii,otb,homologous points,matches,import").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Reads tie points measured by other tools and writes rpcblock's measurement table "
            "(point_id, image_id, sample, line in the RPC pixel convention: centre of the first "
            "pixel = (0, 0)), the input of the block adjustment.\n\n"
            "Multiple points (MicMac MMVII): one CSV per image with the columns Pt.x, Pt.y, Id; "
            "the image id is the file name without .csv and the image's extension "
            "(PMUL-SPOT_1A.tif.csv is image PMUL-SPOT_1A).\n"
            "OTB pairs (HomologousPointsExtraction's text output) and match lists: one file per "
            "image pair, one match per line as x1 y1 x2 y2. Name the files "
            "IMAGE1__IMAGE2.txt (the two image ids joined by two underscores), or give the two "
            "image ids for a single file. Matches of "
            "all pairs that share a pixel are linked into one multi-image point; a point that "
            "would land twice in one image is dropped.\n\n"
            "Pixel convention of the files: by default the format's own (MMVII: pixel centres; "
            "OTB: the first pixel's centre at (0.5, 0.5)). " + PIXEL_HELP)

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.addParameter(QgsProcessingParameterEnum(
            self.FORMAT, self.tr("Format"), options=[
                self.tr("Multiple points, one CSV per image (MicMac MMVII)"),
                self.tr("Homologous points, one file per pair (OTB)"),
                self.tr("Match list x1 y1 x2 y2, one file per pair")], defaultValue=0))
        self.addParameter(QgsProcessingParameterMultipleLayers(
            self.FILES, self.tr("Measurement files"), layerType=SOURCE_FILE))
        for key, label in ((self.FIRST_IMAGE, "Pairs: first image id (single file)"),
                           (self.SECOND_IMAGE, "Pairs: second image id (single file)")):
            self.addParameter(QgsProcessingParameterString(key, self.tr(label), optional=True))
        self.addParameter(advanced(QgsProcessingParameterEnum(
            self.CONVENTION, self.tr("Pixel convention of the files"), options=[
                self.tr("The format's own"), self.tr("Centre of first pixel = (0, 0)"),
                self.tr("Corner of first pixel = (0, 0), centre (0.5, 0.5)")], defaultValue=0)))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT, self.tr("Measurements")))
        self.addOutput(QgsProcessingOutputNumber(self.N_MEASUREMENTS, self.tr("Measurements")))
        self.addOutput(QgsProcessingOutputNumber(self.N_POINTS, self.tr("Points")))

    def process(self, parameters, context, feedback):
        fmt = self.parameterAsEnum(parameters, self.FORMAT, context)
        files = self.parameterAsFileList(parameters, self.FILES, context)
        if not files:
            raise QgsProcessingException(self.tr("No measurement file given."))
        if fmt == 0:
            imported = run_core(read_multiple_points, files)
        else:
            first = self.parameterAsString(parameters, self.FIRST_IMAGE, context).strip()
            second = self.parameterAsString(parameters, self.SECOND_IMAGE, context).strip()
            if (first or second) and len(files) > 1:
                raise QgsProcessingException(self.tr(
                    "Image ids can be given for a single pairs file only; name several files "
                    "<image1>__<image2>.txt instead."))
            pairs = []
            for k, path in enumerate(files):
                if feedback.isCanceled():
                    raise QgsProcessingException(self.tr("Cancelled."))
                a, b = run_core(pair_of_file, path, first, second)
                m = finite_matches(path, run_core(read_pairs, path), feedback)
                feedback.pushInfo(self.tr("{} and {}: {} matches").format(a, b, len(m)))
                pairs.append((a, b, m))
                feedback.setProgress(80.0 * (k + 1) / len(files))
            imported = run_core(link_pairs, pairs)
        for note in imported.notes:
            feedback.pushWarning(note)
        choice = self.parameterAsEnum(parameters, self.CONVENTION, context)
        convention = FORMAT_CONVENTION[fmt] if choice == 0 else PixelConvention(choice - 1)
        s, l = to_rpc_pixels(imported.sample, imported.line, convention)
        pid = np.asarray(imported.point_id).astype(str)
        iid = np.asarray(imported.image_id).astype(str)
        keep = usable_rows(pid, iid, s, l, feedback)
        pid, iid, s, l = pid[keep], iid[keep], s[keep], l[keep]
        fields = make_fields(FIELDS)
        sink, dest = output_sink(self, parameters, self.OUTPUT, context, fields,
                                 WKB_NOGEOMETRY, QgsCoordinateReferenceSystem())
        for k in range(pid.size):
            f = QgsFeature(fields)
            f.setAttributes([str(pid[k]), str(iid[k]), float(s[k]), float(l[k])])
            add_feature(sink, f, tr("the measurements"), dest)
        del sink
        hist = np.bincount(np.unique(pid, return_counts=True)[1])
        feedback.pushInfo(self.tr("Points by number of images: {}").format(
            ", ".join(f"{n}: {int(c)}" for n, c in enumerate(hist) if c)))
        feedback.setProgress(100)
        return {self.OUTPUT: dest, self.N_MEASUREMENTS: int(pid.size),
                self.N_POINTS: int(hist.sum())}


def finite_matches(path, matches, feedback):
    """The matches x1 y1 x2 y2 (pixels, shape (n, 4)) of the file ``path``
    whose four coordinates are finite; the others are left out with a
    warning that counts them and gives the first."""
    bad = ~np.isfinite(matches).all(axis=1)
    if bad.any():
        first = ", ".join(" ".join(f"{v:g}" for v in row) for row in matches[bad][:3])
        feedback.pushWarning(tr(
            "{}: {} of its {} matches have pixel coordinates that are not finite (NaN or "
            "infinity) and are left out (first: {}).").format(
                path, int(bad.sum()), len(matches), first))
    return matches[~bad]


def usable_rows(point_id, image_id, sample, line, feedback):
    """Mask of the measurements with a point id, an image id and finite
    pixel coordinates; the others are left out with a warning that counts
    them and names the first. Raises QgsProcessingException when none is
    left."""
    no_id = (np.char.strip(point_id) == "") | (np.char.strip(image_id) == "")
    not_finite = ~(np.isfinite(sample) & np.isfinite(line))
    bad = no_id | not_finite
    if bad.all():
        raise QgsProcessingException(tr(
            "None of the {} imported measurements is usable: {} have no point or image id, {} "
            "pixel coordinates that are not finite (NaN or infinity). Check the files' "
            "format (FORMAT) and columns.").format(bad.size, int(no_id.sum()),
                                                    int(not_finite.sum())))
    for mask, what in ((no_id, tr("an empty point or image id")),
                       (not_finite & ~no_id, tr("pixel coordinates that are not finite "
                                                "(NaN or infinity)"))):
        if mask.any():
            first = [f"'{p}' in '{i}'" for p, i in zip(point_id[mask][:5].tolist(),
                                                       image_id[mask][:5].tolist())]
            feedback.pushWarning(tr("{} measurement(s) with {} left out (first: {}).").format(
                int(mask.sum()), what, ", ".join(first)))
    return ~bad
