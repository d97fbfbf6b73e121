"""The inputs of the block adjustment, read from its parameters
(``adjustment_params``): the surveyed points, the block through the intake
policy (a :class:`Block`), the sigmas and each method's settings."""

from dataclasses import dataclass, replace

import numpy as np
from qgis.core import QgsCoordinateTransform, QgsCsException, QgsProcessingException

from ..core.adjust.adaptive import AdaptiveSettings, Robust
from ..core.adjust.bundle import BundleSettings
from ..core.adjust.dem_correction import DemCorrectionMode
from ..core.adjust.kernel import IterationSettings
from ..core.adjust.l1 import L1_ITERATION, L1Settings
from ..core.adjust.planar import PlanarSettings
from ..core.data.block import BiasModel, Problem, Sigmas, build_problem, supported_bias_model
from ..core.data.connectivity import connected_parts, connectivity_warnings
from ..core.data.intake import Intake, admit
from ..core.data.heights import HEIGHT_UNITS, check_survey_heights
from ..core.geometry.dem import Dem, VerticalReference, geoid_undulation, vertical_of_crs
from . import inputs
from .adjustment_params import (BIAS_AUTO, BIAS_MODEL, CHECK_HEIGHT_FIELD, CHECK_ID_FIELD,
                                CHECKPOINTS, DEM_CLUSTER, DEM_CORRECTION, DEM_HEIGHT_UNIT,
                                DEM_SIGMA, ESTIMATE_SIGMAS, GCP_HEIGHT_FIELD,
                                GCP_HEIGHT_UNIT, GCP_ID_FIELD, GCP_VERTICAL,
                                GCP_VERTICAL_AUTO, GCPS,
                                L1_BOUND_BIAS, L1_BOUND_HEIGHT, L1_BOUND_PLANE, L1_POLISH,
                                MAX_ITERATIONS, MIN_ANGLE, PRECISION, ROBUST, SIGMA_BIAS,
                                SIGMA_BIAS_LINEAR, SIGMA_GCP_HEIGHT, SIGMA_GCP_IMAGE,
                                SIGMA_GCP_PLANE, SIGMA_TP, STRICT, TOL_HEIGHT, TOL_PLANE)
from .corecall import Stages, run_core
from .i18n import tr
from .layers import find_field, id_text, wgs84

#: The choices of BIAS_MODEL, ROBUST and DEM_CORRECTION, in their order.
BIAS_MODELS = [BiasModel.SHIFT, BiasModel.SHIFT_DRIFT, BiasModel.AFFINE]
ROBUST_STAGES = [Robust.HUBER, Robust.L1, Robust.NONE]
DEM_CORRECTIONS = [DemCorrectionMode.GCPS, DemCorrectionMode.JOINT, DemCorrectionMode.NONE]

@dataclass(frozen=True)
class Block:
    """What an adjustment run reads: the problem, the DEM (heights above
    the WGS84 ellipsoid), what the intake did with every row and point
    given, and the warnings about the inputs, which the result reports
    again (``warnings``)."""

    problem: Problem
    dem: Dem
    intake: Intake
    warnings: tuple
    #: BIAS_MODEL is Auto: ``problem.bias_model`` is the richest candidate.
    auto_bias: bool = False
    #: Ids of the GCPs from a reference image (the GCP layer's ``source``),
    #: those the intake left out included.
    reference: frozenset = frozenset()


def read_block(alg, parameters, context, feedback, stages=None):
    """The :class:`Block` of the common inputs, through the intake policy;
    the warnings go to ``feedback`` as they are found, the reading times to
    ``stages`` (a corecall.Stages)."""
    stages = stages if stages is not None else Stages()
    with stages("reading the images"):
        models = inputs.images(alg, parameters, context, feedback)
    with stages("reading the measurements"):
        meas = inputs.measurements(alg, parameters, context, feedback, allow_duplicates=True)
    with stages("reading the GCPs and check points"):
        control = read_surveyed(alg, parameters, GCPS, GCP_ID_FIELD, GCP_HEIGHT_FIELD, context,
                                feedback)
        check = read_surveyed(alg, parameters, CHECKPOINTS, CHECK_ID_FIELD, CHECK_HEIGHT_FIELD,
                              context, feedback)
        control, survey_stated = to_ellipsoidal(alg, parameters, GCPS, control, context,
                                                feedback)
        check, _ = to_ellipsoidal(alg, parameters, CHECKPOINTS, check, context, feedback)
        own_sigma, reference = read_own_sigmas(alg, parameters, context, feedback)
    strict = alg.parameterAsBool(parameters, STRICT, context)
    with stages("intake"):
        intake = run_core(admit, models, meas, control, check, strict)
    for message in intake.warnings():
        feedback.pushWarning(message)
    with stages("reading the DEM"):
        dem = inputs.dem(alg, parameters, context, intake.models, HEIGHT_UNITS[
            alg.parameterAsEnum(parameters, DEM_HEIGHT_UNIT, context)])
    auto = alg.parameterAsEnum(parameters, BIAS_MODEL, context) == BIAS_AUTO
    model, warnings = _model_and_warnings(alg, parameters, context, feedback, dem, intake.control,
                                          survey_stated)
    for m in warnings:
        feedback.pushWarning(m)
    with stages("building the problem"):
        problem = run_core(build_problem, intake.models, intake.meas, intake.control,
                           intake.check, model, sigmas(alg, parameters, context),
                           allow_outside=True, control_sigma=own_sigma, reference=reference)
    feedback.pushInfo(tr(
        "{} images, {} points ({} GCPs, {} check points), {} measurements").format(
            problem.n_images, problem.n_points, len(intake.control), len(intake.check),
            problem.n_obs))
    n_ref = int(problem.is_reference().sum())
    if n_ref:
        feedback.pushInfo(tr("{} of the GCPs come from a reference image (their own sigmas; "
                             "their heights from the DEM, left out of its correction)").format(
                                 n_ref))
    parts = connectivity_warnings(run_core(connected_parts, problem)[0])
    for m in parts:
        feedback.pushWarning(m)
    return Block(problem, dem, intake, tuple(warnings) + tuple(parts), auto,
                 frozenset(reference))


def _model_and_warnings(alg, parameters, context, feedback, dem, control, survey_stated):
    """The bias model the GCPs support, and the warnings about the model
    and the DEM (the DEM's vertical note is information when the DEM states
    its datum); GCP heights in other units or another datum than the DEM's
    stop the run (core.data.heights.check_survey_heights)."""
    index = alg.parameterAsEnum(parameters, BIAS_MODEL, context)
    if index == BIAS_AUTO:
        # The candidates go up to the affine model; the choice says why.
        model, warnings = BiasModel.AFFINE, []
    else:
        model, message = supported_bias_model(BIAS_MODELS[index], len(control))
        warnings = [message] if message else []
    dem_assumed = dem.vertical_note.startswith("DEM heights: the DEM has no vertical CRS")
    if dem_assumed:
        warnings.append(dem.vertical_note)
    elif dem.vertical_note:
        feedback.pushInfo(dem.vertical_note)
    if dem.range_note:
        feedback.pushInfo(dem.range_note)
    warnings += list(dem.notes)
    heights = run_core(check_survey_heights, control, dem,
                       alg.parameterAsDouble(parameters, DEM_SIGMA, context),
                       dem_stated=not dem_assumed, survey_stated=survey_stated)
    if heights.errors:
        raise QgsProcessingException(" ".join(heights.errors))
    warnings += list(heights.warnings)
    if dem.filled_cells:
        warnings.append(
            f"The DEM has holes: {dem.filled_cells} nodata cells enclosed by valid heights "
            "were interpolated (GDAL's fill from their rim); nodata at its edges is missing "
            "cover and stays so.")
    return model, warnings


def read_surveyed(alg, parameters, layer_key, id_key, h_key, context, feedback=None):
    """point_id -> (lon, lat, h) of a GCP or check point layer (EPSG:4326,
    metres above the ellipsoid)."""
    source = alg.parameterAsSource(parameters, layer_key, context)
    if source is None:
        return {}
    id_field, h_field = _surveyed_columns(alg, parameters, source.fields().names(), layer_key,
                                          id_key, h_key, context, feedback)
    crs = source.sourceCrs()
    if not crs.isValid():
        raise QgsProcessingException(f"The {layer_key} layer has no valid CRS.")
    xform = QgsCoordinateTransform(crs, wgs84(), context.transformContext())
    out = {}
    twice = []
    for f in source.getFeatures():
        pid, xyz = _surveyed_point(f, id_field, h_field, xform, layer_key)
        if pid in out:
            if np.allclose(out[pid], xyz, rtol=0.0, atol=1e-9):
                twice.append(pid)
                continue
            raise QgsProcessingException(f"{layer_key}: point id '{pid}' appears twice with "
                                         "different coordinates.")
        out[pid] = xyz
    if twice and feedback is not None:
        feedback.pushWarning(f"{layer_key}: {len(twice)} point(s) given twice with the same "
                             f"coordinates ({', '.join(twice[:5])}); each is used once.")
    return out


def to_ellipsoidal(alg, parameters, layer_key, points, context, feedback):
    """``points`` (point_id -> (lon, lat, h), degrees and the layer's
    heights) with their heights in metres above the WGS84 ellipsoid:
    GCP_HEIGHT_UNIT converted to metres, a geoid of GCP_VERTICAL (Auto: the
    vertical part of the layer ``layer_key``'s CRS) added back; and whether
    the datum was stated (chosen, or the layer's CRS) rather than assumed."""
    if not points:
        return points, False
    unit = HEIGHT_UNITS[alg.parameterAsEnum(parameters, GCP_HEIGHT_UNIT, context)]
    index = alg.parameterAsEnum(parameters, GCP_VERTICAL, context)
    if index == GCP_VERTICAL_AUTO:
        crs = alg.parameterAsSource(parameters, layer_key, context).sourceCrs()
        ref = run_core(vertical_of_crs, crs.authid() or crs.toWkt())
        stated = ref is not None
        ref = ref or VerticalReference.ELLIPSOID
    else:
        ref, stated = VerticalReference(index), True
    ids = list(points)
    xyz = np.array([points[p] for p in ids], dtype=float)
    h = xyz[:, 2] * unit
    if ref is not VerticalReference.ELLIPSOID:
        h = h + run_core(geoid_undulation, xyz[:, 0], xyz[:, 1], ref)
        feedback.pushInfo(tr("{}: heights above the {} geoid, converted to ellipsoidal "
                             "heights.").format(layer_key, ref.name))
    return {p: (float(x), float(y), float(z)) for p, x, y, z in
            zip(ids, xyz[:, 0], xyz[:, 1], h)}, stated


#: Optional fields of a GCP layer: its points' own sigmas (metres) and
#: where they come from (``reference``: rpcblock:referencegcps).
OWN_SIGMA_FIELDS = ("sigma_plane", "sigma_height")
SOURCE_FIELD = "source"


def read_own_sigmas(alg, parameters, context, feedback=None):
    """The GCPs' own sigmas, point_id -> (sigma_plane, sigma_height) in
    metres, from the GCP layer's ``sigma_plane`` and ``sigma_height``
    fields when it has both (empty values: the GCP sigmas of the
    parameters), and the ids whose ``source`` field says ``reference``."""
    source = alg.parameterAsSource(parameters, GCPS, context)
    if source is None:
        return {}, set()
    names = {n.lower(): n for n in source.fields().names()}
    id_field, _ = _surveyed_columns(alg, parameters, source.fields().names(), GCPS,
                                    GCP_ID_FIELD, GCP_HEIGHT_FIELD, context, None)
    has_sigma = all(f in names for f in OWN_SIGMA_FIELDS)
    src = names.get(SOURCE_FIELD)
    if not has_sigma and src is None:
        return {}, set()
    own, reference = {}, set()
    for f in source.getFeatures():
        pid = id_text(f[id_field])
        if src is not None and str(f[src]).strip().lower() == "reference":
            reference.add(pid)
        if not has_sigma:
            continue
        vals = []
        for key in OWN_SIGMA_FIELDS:
            v = f[names[key]]
            try:
                vals.append(float(v))
            except (TypeError, ValueError):
                vals.append(float("nan"))
        if any(np.isfinite(vals)):
            if not all(v > 0 for v in vals if np.isfinite(v)):
                raise QgsProcessingException(
                    f"{GCPS}: point '{pid}' has {OWN_SIGMA_FIELDS[0]}, {OWN_SIGMA_FIELDS[1]} "
                    f"= {vals[0]:g}, {vals[1]:g}: sigmas must be positive metres.")
            own[pid] = tuple(vals)
    return own, reference


def _surveyed_columns(alg, parameters, names, layer_key, id_key, h_key, context, feedback):
    """(id field, height field or "" for the geometry's Z) of a surveyed
    point layer with the fields ``names``."""
    id_field = alg.parameterAsString(parameters, id_key, context) or "point_id"
    h_field = alg.parameterAsString(parameters, h_key, context)
    id_field = find_field(names, id_field, "point id", layer_key, feedback)
    if h_field:
        if parameters.get(h_key) in (None, "") and \
                h_field.lower() not in [n.lower() for n in names]:
            h_field = ""     # default name absent: use the geometry's Z
        else:
            h_field = find_field(names, h_field, "height", layer_key, feedback)
    return id_field, h_field


def _surveyed_point(f, id_field, h_field, xform, layer_key):
    """(point_id, (lon, lat, h)) of the feature ``f`` of a surveyed layer."""
    pid = id_text(f[id_field])
    if pid in ("", "NULL", "None"):
        raise QgsProcessingException(f"{layer_key}: feature {f.id()} has an empty point id.")
    g = f.geometry()
    if g is None or g.isEmpty():
        raise QgsProcessingException(f"{layer_key}: point '{pid}' has no geometry.")
    pt = g.constGet()
    try:
        p = xform.transform(pt.x(), pt.y())
    except QgsCsException as exc:
        raise QgsProcessingException(f"{layer_key}: point '{pid}' cannot be transformed "
                                     f"to EPSG:4326: {exc}") from None
    if h_field:
        hv = f[h_field]
        try:
            h = float(hv)
        except (TypeError, ValueError):
            raise QgsProcessingException(f"{layer_key}: point '{pid}' has height "
                                         f"{hv!r}, not a number.") from None
    else:
        h = pt.z() if pt.is3D() else float("nan")
    if not np.isfinite(h):
        raise QgsProcessingException(
            f"{layer_key}: point '{pid}' has no height (field '{h_field}' empty and no "
            "Z in the geometry).")
    return pid, (p.x(), p.y(), h)


def report_domain(problem, estimate):
    """Warnings (returned; shown and reported with the result's) about
    measurements whose ray meets the DEM far outside the RPC's normalised
    domain (the model extrapolates there)."""
    per = estimate.per_measurement
    messages = list(estimate.notes)
    for i in np.nonzero(per.outside_domain)[0][:20]:
        messages.append(tr(
            "Point '{}' in image '{}' lies far outside the RPC's domain (extrapolated "
            "model).").format(problem.point_ids[problem.obs_point[i]],
                              problem.image_ids[problem.obs_image[i]]))
    return messages


def sigmas(alg, parameters, context):
    """The a-priori sigmas (pixels, metres) of the model parameters."""
    d = alg.parameterAsDouble
    return Sigmas(image_tp=d(parameters, SIGMA_TP, context),
                  image_gcp=d(parameters, SIGMA_GCP_IMAGE, context),
                  gcp_plane=d(parameters, SIGMA_GCP_PLANE, context),
                  gcp_height=d(parameters, SIGMA_GCP_HEIGHT, context),
                  bias=d(parameters, SIGMA_BIAS, context),
                  bias_linear=d(parameters, SIGMA_BIAS_LINEAR, context),
                  dem=d(parameters, DEM_SIGMA, context))


def iteration_settings(alg, parameters, context, base=IterationSettings(), precision=True):
    """The iteration's settings of every method: MAX_ITERATIONS, TOL_PLANE,
    TOL_HEIGHT and PRECISION over ``base``; ``precision`` False leaves out
    the a-posteriori precision whatever PRECISION says (a later stage
    computes its own)."""
    return run_core(
        replace, base, max_iterations=alg.parameterAsInt(parameters, MAX_ITERATIONS, context),
        tol_plane=alg.parameterAsDouble(parameters, TOL_PLANE, context),
        tol_height=alg.parameterAsDouble(parameters, TOL_HEIGHT, context),
        precision=precision and alg.parameterAsBool(parameters, PRECISION, context))


def planar_settings(alg, parameters, context, precision=True):
    """Settings of the planar adjustment (``precision`` as in
    :func:`iteration_settings`)."""
    return PlanarSettings(iteration_settings(alg, parameters, context, precision=precision))


def bundle_settings(alg, parameters, context):
    """Settings of the 3D bundle adjustment."""
    return run_core(BundleSettings, iteration=iteration_settings(alg, parameters, context),
                    min_angle=alg.parameterAsDouble(parameters, MIN_ANGLE, context))


def l1_settings(alg, parameters, context):
    """Settings of the L1 refinement."""
    d = alg.parameterAsDouble
    return run_core(
        L1Settings, iteration=iteration_settings(alg, parameters, context, L1_ITERATION),
        bound_plane=d(parameters, L1_BOUND_PLANE, context),
        bound_height=d(parameters, L1_BOUND_HEIGHT, context),
        bound_bias=d(parameters, L1_BOUND_BIAS, context),
        polish=alg.parameterAsBool(parameters, L1_POLISH, context))


def adaptive_settings(alg, parameters, context):
    """Settings of the adaptive adjustment."""
    return run_core(
        AdaptiveSettings, iteration=iteration_settings(alg, parameters, context),
        robust=ROBUST_STAGES[alg.parameterAsEnum(parameters, ROBUST, context)],
        estimate_sigmas=alg.parameterAsBool(parameters, ESTIMATE_SIGMAS, context),
        dem_correction=DEM_CORRECTIONS[alg.parameterAsEnum(parameters, DEM_CORRECTION, context)],
        dem_cluster=alg.parameterAsDouble(parameters, DEM_CLUSTER, context),
        choose_bias_model=alg.parameterAsEnum(parameters, BIAS_MODEL, context) == BIAS_AUTO)
