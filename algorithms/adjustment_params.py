"""The parameters of the block adjustment (rpcblock:geoposition and its
single-method steps), group by group in the dialog's order: the surveyed
points, the model and its sigmas, the method and each method's options, and
the outputs.

Which options a method has is one table, ``METHOD_OPTIONS``: an algorithm
that offers some methods shows the options of those alone."""

from qgis.core import (QgsProcessingOutputNumber, QgsProcessingParameterBoolean,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterFeatureSource, QgsProcessingParameterField,
                       QgsProcessingParameterFileDestination,
                       QgsProcessingParameterFolderDestination, QgsProcessingParameterNumber)

from ..core.adjust.adaptive import AdaptiveSettings
from .compat import FIELD_ANY, NUMBER_DOUBLE, NUMBER_INTEGER, SOURCE_VECTOR_POINT
from .i18n import tr
from .params import advanced

GCPS = "GCPS"
GCP_ID_FIELD = "GCP_ID_FIELD"
GCP_HEIGHT_FIELD = "GCP_HEIGHT_FIELD"
CHECKPOINTS = "CHECKPOINTS"
CHECK_ID_FIELD = "CHECK_ID_FIELD"
CHECK_HEIGHT_FIELD = "CHECK_HEIGHT_FIELD"
GCP_HEIGHT_UNIT = "GCP_HEIGHT_UNIT"
GCP_VERTICAL = "GCP_VERTICAL"
#: GCP_VERTICAL's index of "Auto" (after the ellipsoid and the two geoids,
#: in DEM_VERTICAL's order).
GCP_VERTICAL_AUTO = 3
DEM_HEIGHT_UNIT = "DEM_HEIGHT_UNIT"
DEM_SIGMA = "DEM_SIGMA"
BIAS_MODEL = "BIAS_MODEL"
#: BIAS_MODEL's index of "Auto" (after the three fixed models, whose indices scripts use).
BIAS_AUTO = 3
SIGMA_TP = "SIGMA_TP"
SIGMA_GCP_IMAGE = "SIGMA_GCP_IMAGE"
SIGMA_GCP_PLANE = "SIGMA_GCP_PLANE"
SIGMA_GCP_HEIGHT = "SIGMA_GCP_HEIGHT"
SIGMA_BIAS = "SIGMA_BIAS"
SIGMA_BIAS_LINEAR = "SIGMA_BIAS_LINEAR"
MAX_ITERATIONS = "MAX_ITERATIONS"
TOL_PLANE = "TOL_PLANE"
TOL_HEIGHT = "TOL_HEIGHT"
PRECISION = "PRECISION"
FORCE_OUTPUT = "FORCE_OUTPUT"
STRICT = "STRICT"
METHOD = "METHOD"
REMOVE_BLUNDERS = "REMOVE_BLUNDERS"
L1_BOUND_PLANE = "L1_BOUND_PLANE"
L1_BOUND_HEIGHT = "L1_BOUND_HEIGHT"
L1_BOUND_BIAS = "L1_BOUND_BIAS"
L1_POLISH = "L1_POLISH"
MIN_ANGLE = "MIN_ANGLE"
ROBUST = "ROBUST"
ESTIMATE_SIGMAS = "ESTIMATE_SIGMAS"
DEM_CORRECTION = "DEM_CORRECTION"
DEM_CLUSTER = "DEM_CLUSTER"
OUTPUT_POINTS = "OUTPUT_POINTS"
OUTPUT_IMAGES = "OUTPUT_IMAGES"
OUTPUT_RESIDUALS = "OUTPUT_RESIDUALS"
OUTPUT_RPC_FOLDER = "OUTPUT_RPC_FOLDER"
OUTPUT_REPORT = "OUTPUT_REPORT"
#: The numbers every adjustment returns.
RESULT_KEYS = ("RMS_X", "RMS_Y", "RMS_PLANE", "RMS_Z", "MAX_PLANE", "MAX_Z", "N_CHECK",
               "ITERATIONS", "CONVERGED", "RMS_PX", "RMS_PX_ALL", "SIGMA0", "N_FLAGGED",
               "DEM_BIAS_M", "SIGMA_PX", "SIGMA_DEM_M", "N_ANOMALIES")

#: METHOD indices; scripts rely on them, so new methods are appended.
PLANAR, PLANAR_L1, BUNDLE, ADAPTIVE = range(4)
ALL_METHODS = (PLANAR, PLANAR_L1, BUNDLE, ADAPTIVE)
#: The advanced options of each method. QGIS has one advanced group: an
#: algorithm shows those of its methods one method after the other.
METHOD_OPTIONS = {
    PLANAR: (),
    PLANAR_L1: (L1_BOUND_PLANE, L1_BOUND_HEIGHT, L1_BOUND_BIAS, L1_POLISH),
    BUNDLE: (MIN_ANGLE,),
    ADAPTIVE: (ROBUST, ESTIMATE_SIGMAS, DEM_CORRECTION, DEM_CLUSTER),
}


def point_layer_parameters():
    """GCPS and CHECKPOINTS, each with its id and height columns."""
    out = []
    for layer, id_key, h_key, label, short in (
            (GCPS, GCP_ID_FIELD, GCP_HEIGHT_FIELD, "Ground control points", "GCP"),
            (CHECKPOINTS, CHECK_ID_FIELD, CHECK_HEIGHT_FIELD, "Check points", "Check point")):
        points = QgsProcessingParameterFeatureSource(layer, tr(label),
                                                     types=[SOURCE_VECTOR_POINT], optional=True)
        points.setHelp(tr("Point layer in any CRS; heights from the height field or, when "
                          "it is empty, the geometry's Z, in metres above the WGS84 ellipsoid "
                          "unless the height unit and datum options below say otherwise."))
        out += [points,
                QgsProcessingParameterField(
                    id_key, tr(short + " id field"), defaultValue="point_id",
                    parentLayerParameterName=layer, type=FIELD_ANY, optional=True),
                QgsProcessingParameterField(
                    h_key, tr(short + " height field (empty: geometry Z)"),
                    defaultValue="height", parentLayerParameterName=layer, type=FIELD_ANY,
                    optional=True)]
    vertical = QgsProcessingParameterEnum(
        GCP_VERTICAL, tr("GCP and check point heights are referenced to"),
        options=[tr("WGS84 ellipsoid"), tr("EGM96 geoid"), tr("EGM2008 geoid"),
                 tr("Auto: the layer's vertical CRS, else the ellipsoid")],
        defaultValue=GCP_VERTICAL_AUTO)
    vertical.setHelp(tr("Heights above a geoid (orthometric, 'above sea level') are converted "
                        "to ellipsoidal heights through PROJ. Auto reads the vertical part of "
                        "each layer's CRS (a compound CRS such as EPSG:4326+5773, WGS 84 + "
                        "EGM96 height); a layer without one is taken as ellipsoidal, and GCP "
                        "heights that then differ from the DEM by about the local geoid "
                        "undulation stop the run with a message naming this option."))
    unit = advanced(QgsProcessingParameterEnum(
        GCP_HEIGHT_UNIT, tr("GCP and check point height unit"), options=height_unit_names(),
        defaultValue=0))
    unit.setHelp(tr("The unit of the surveyed heights (field or Z), converted to metres. GCP "
                    "heights that look like feet against a DEM in metres stop the run."))
    return out + [vertical, unit]


def height_unit_names():
    """The options of GCP_HEIGHT_UNIT and DEM_HEIGHT_UNIT, in
    core.data.heights.HEIGHT_UNITS order."""
    return [tr("Metres"), tr("International feet (0.3048 m)"),
            tr("US survey feet (1200/3937 m)")]


def dem_unit_parameters():
    """DEM_HEIGHT_UNIT (advanced), beside the DEM's datum."""
    unit = advanced(QgsProcessingParameterEnum(
        DEM_HEIGHT_UNIT, tr("DEM height unit"), options=height_unit_names(), defaultValue=0))
    unit.setHelp(tr("The unit of the DEM's heights, converted to metres on reading. A DEM "
                    "whose heights look like feet against the GCP heights stops the run."))
    return [unit]


def model_parameters():
    """DEM_SIGMA and BIAS_MODEL, then (advanced) the sigmas, the iteration
    limits, and the precision, force-output and strict switches."""
    sigma = QgsProcessingParameterNumber(
        DEM_SIGMA, tr("DEM height sigma (metres)"), type=NUMBER_DOUBLE,
        defaultValue=5.0, minValue=1e-3)
    sigma.setHelp(tr("Standard deviation of the DEM's heights; the adaptive "
                     "method estimates it and starts from this value."))
    model = QgsProcessingParameterEnum(
        BIAS_MODEL, tr("Bias model per image"),
        options=[tr("Shift (e0, f0)"), tr("Shift and drift (e0, e2, f0, f2)"),
                 tr("Affine (e0, e1, e2, f0, f1, f2)"),
                 tr("Auto: the one whose fit predicts left-out GCPs best")],
        defaultValue=BIAS_AUTO)
    model.setHelp(tr("Auto fits each model with every GCP left out in turn and keeps the "
                     "simplest unless a richer one has a smaller error at the left-out GCPs "
                     "by more than one standard error; with one or two GCPs "
                     "the shift, without GCPs the affine model. The log and the report say "
                     "which and why."))
    out = [sigma, model]
    for key, label, default in (
            (SIGMA_TP, "Tie point measurement sigma (pixels)", 0.5),
            (SIGMA_GCP_IMAGE, "GCP and check point measurement sigma (pixels)", 0.5),
            (SIGMA_GCP_PLANE, "GCP planimetric sigma (metres)", 0.1),
            (SIGMA_GCP_HEIGHT, "GCP height sigma (metres)", 0.2),
            (SIGMA_BIAS, "Prior sigma of the shifts e0, f0 (pixels)", 10.0),
            (SIGMA_BIAS_LINEAR, "Prior sigma of the linear terms (pixels at the image edge)",
             2.0)):
        out.append(advanced(QgsProcessingParameterNumber(
            key, tr(label), type=NUMBER_DOUBLE, defaultValue=default, minValue=1e-6)))
    for key, label, default, kind in (
            (MAX_ITERATIONS, "Maximum iterations", 30, NUMBER_INTEGER),
            (TOL_PLANE, "Convergence threshold, point corrections (metres)", 1e-3, NUMBER_DOUBLE),
            (TOL_HEIGHT, "Convergence threshold, height changes (metres)", 1e-3, NUMBER_DOUBLE)):
        out.append(advanced(QgsProcessingParameterNumber(
            key, tr(label), type=kind, defaultValue=default,
            minValue=1e-9 if kind == NUMBER_DOUBLE else 1,
            maxValue=1e9 if kind == NUMBER_DOUBLE else 10000)))
    for key, label, default in (
            (PRECISION, "Compute a-posteriori precision (sigmas of parameters and points)", True),
            (FORCE_OUTPUT, "Write the outputs of a run that diverged or did not converge "
                           "(refined RPCs included)", False),
            (STRICT, "Strict: stop on any data anomaly (duplicates, one-image tie points, "
                     "unmeasured GCPs, images without measurements...) instead of warning "
                     "and going on", False)):
        out.append(advanced(QgsProcessingParameterBoolean(key, tr(label), defaultValue=default)))
    return out


def method_parameters(methods):
    """METHOD when ``methods`` (METHOD indices) offer a choice, REMOVE_BLUNDERS,
    and the advanced options of ``methods`` (``METHOD_OPTIONS``), method
    after method."""
    out = []
    if len(methods) > 1:
        out.append(QgsProcessingParameterEnum(
            METHOD, tr("Method"), options=[
                tr("Planar"), tr("Planar + L1"), tr("3D bundle adjustment"),
                tr("Adaptive (3D points, DEM heights observed)")],
            defaultValue=ADAPTIVE))
    blunders = QgsProcessingParameterBoolean(
        REMOVE_BLUNDERS, tr("Remove flagged measurements and adjust again"), defaultValue=False)
    blunders.setHelp(tr("Iterative data snooping: after each adjustment the worst measurement "
                        "of every point whose standardised residual exceeds 4 is left out, "
                        "until none is left (at most 10 rounds)."))
    out.append(blunders)
    options = _method_options()
    out += [advanced(options[key]) for m in methods for key in METHOD_OPTIONS[m]]
    return out


def _method_options():
    """Every method's options, by key (``METHOD_OPTIONS`` picks among them)."""
    options = {
        key: QgsProcessingParameterNumber(key, tr(label), type=NUMBER_DOUBLE,
                                          defaultValue=default, minValue=0.0)
        for key, label, default in (
            (L1_BOUND_PLANE, "L1: initial bound of planimetric corrections (metres)", 20.0),
            (L1_BOUND_HEIGHT, "L1: initial bound of height corrections (metres)", 20.0),
            (L1_BOUND_BIAS, "L1: initial bound of bias corrections (pixels)", 2.0))}
    options[L1_POLISH] = QgsProcessingParameterBoolean(
        L1_POLISH, tr("L1: least-squares planar polish on the measurements L1 did not flag"),
        defaultValue=False)
    options[MIN_ANGLE] = QgsProcessingParameterNumber(
        MIN_ANGLE, tr("Bundle: smallest acceptable intersection angle (degrees)"),
        type=NUMBER_DOUBLE, defaultValue=5.0, minValue=0.0)
    options[ROBUST] = QgsProcessingParameterEnum(
        ROBUST, tr("Adaptive: blunder search before least squares"),
        options=[tr("Huber iterations"), tr("Huber iterations, then L1 programs"), tr("None")],
        defaultValue=0)
    options[ESTIMATE_SIGMAS] = QgsProcessingParameterBoolean(
        ESTIMATE_SIGMAS, tr("Adaptive: estimate the sigmas of the measurements, the DEM and "
                            "the linear bias terms from the data"), defaultValue=True)
    p = options[DEM_CORRECTION] = QgsProcessingParameterEnum(
        DEM_CORRECTION, tr("Adaptive: DEM correction (3 GCPs or more)"),
        options=[tr("From the GCP heights"),
                 tr("Estimated with the adjustment (GCPs and stereo points)"), tr("None")],
        defaultValue=0)
    p.setHelp(tr("An offset (and a tilt where the GCPs find one significant) of the DEM "
                 "against the GCP heights. Estimating it with the adjustment also uses "
                 "the points whose rays see their heights: better on small stereo "
                 "blocks, but on large blocks with few GCPs it follows the rays' own "
                 "height datum."))
    p = options[DEM_CLUSTER] = QgsProcessingParameterNumber(
        DEM_CLUSTER, tr("Adaptive: distance over which the DEM's errors are correlated (m)"),
        type=NUMBER_DOUBLE, minValue=0.0, defaultValue=AdaptiveSettings.dem_cluster)
    p.setHelp(tr("The DEM heights of points closer than this weigh together like one "
                 "in the image parameters (each point still takes its own DEM height "
                 "at full weight): thousands of matched tie points would otherwise "
                 "count the DEM's local error thousands of times. 0 takes every DEM "
                 "height as independent."))
    return options


def output_parameters():
    """The adjusted points, the image parameters and residuals tables, the
    refined RPCs' folder and the report."""
    return [
        QgsProcessingParameterFeatureSink(OUTPUT_POINTS, tr("Adjusted points")),
        QgsProcessingParameterFeatureSink(OUTPUT_IMAGES, tr("Image parameters"), optional=True),
        QgsProcessingParameterFeatureSink(OUTPUT_RESIDUALS, tr("Residuals per measurement"),
                                          optional=True),
        QgsProcessingParameterFolderDestination(
            OUTPUT_RPC_FOLDER, tr("Folder for refined RPCs (VRT and _RPC.TXT)"),
            optional=True, createByDefault=True),
        QgsProcessingParameterFileDestination(
            OUTPUT_REPORT, tr("HTML report"), fileFilter="HTML files (*.html)",
            optional=True, createByDefault=True),
    ]


def result_outputs():
    """The numbers of ``RESULT_KEYS``, named by their keys."""
    return [QgsProcessingOutputNumber(key, key) for key in RESULT_KEYS]
