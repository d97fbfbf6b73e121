"""The outputs of the block adjustment: one writer per output (the adjusted
points, the image parameters, the residuals, the refined RPCs, the report),
the log of the result and its numbers, called in turn by
:func:`write_outputs`."""

import os

import numpy as np
from qgis.core import QgsFeature, QgsProcessingException

from ..core.adjust.result import Status, height_source
from ..core.data.block import PARAM_NAMES, Role, bias_frame, to_pixel_params
from ..core.data.intake import ADJUSTED, EXCLUDED_ONE_VIEW, ONE_VIEW_ON_DEM, USED, USED_OUTSIDE
from ..core.products.accuracy import (NOT_LOCATED, accuracy_by_part, check_accuracy,
                                      not_located, not_located_warning, per_image_rms,
                                      per_point_rms)
from .adjustment_params import (FORCE_OUTPUT, OUTPUT_IMAGES, OUTPUT_POINTS, OUTPUT_REPORT,
                                OUTPUT_RESIDUALS, OUTPUT_RPC_FOLDER)
from .compat import WKB_POINTZ
from .corecall import run_core, stop_if_cancelled
from .i18n import tr
from .inputs import raster_source
from .layers import BatchWriter, add_feature, make_fields, point_feature, wgs84
from .outputs import output_sink, set_post_processor, table_sink, write_refined
from .params import DEM

ROLE_NAMES = {Role.CONTROL: "control", Role.CHECK: "check", Role.TIE: "tie"}
POINT_FIELDS = (("point_id", "str"), ("role", "str"), ("lon", "float"), ("lat", "float"),
                ("h", "float"), ("n_images", "int"), ("rms_px", "float"),
                ("sigma_e_m", "float"), ("sigma_n_m", "float"), ("sigma_h_m", "float"),
                ("dx_m", "float"), ("dy_m", "float"), ("dh_m", "float"),
                ("height_source", "str"), ("dem_share", "float"), ("status", "str"))
IMAGE_FIELDS = ((("image_id", "str"),) + tuple((n, "float") for n in PARAM_NAMES)
                + tuple((f"sigma_{n}", "float") for n in PARAM_NAMES)
                + (("rms_px", "float"), ("n_measurements", "int"), ("converged", "int")))
RESIDUAL_FIELDS = (("point_id", "str"), ("image_id", "str"), ("role", "str"), ("sample", "float"),
                   ("line", "float"), ("v_sample_px", "float"), ("v_line_px", "float"),
                   ("std_residual", "float"), ("flagged", "int"), ("unresolved", "int"),
                   ("status", "str"))
#: Intake statuses of the measurements that enter the adjustment.
KEPT = (USED, USED_OUTSIDE)


def write_outputs(alg, parameters, context, feedback, block, result):
    """Write every output asked for of the run of ``block`` (an
    adjustment_inputs.Block) that gave ``result``, and return the results
    dictionary.

    A diverged run stops with an error naming the likely cause and the
    remedy; a run that did not converge gets a loud warning and writes no
    refined RPCs; FORCE_OUTPUT writes everything anyway. Each table's sink
    is released before the next output is written: its file is complete
    only then (a GeoPackage otherwise stays without its table when the
    report takes long enough)."""
    force = alg.parameterAsBool(parameters, FORCE_OUTPUT, context)
    check_solution(feedback, result, force)
    result = result.with_warnings(first=block.warnings)
    problem = block.problem
    lost = not_located(problem, result, block.dem)
    acc = check_accuracy(problem, result.state, exclude=lost)
    if acc.not_located:
        result = result.with_warnings(last=(not_located_warning(acc),))
    dest, points = write_points(alg, parameters, context, feedback, block, result, acc, lost)
    out = {OUTPUT_POINTS: dest}
    style_points(context, dest, result.state, acc)
    try:
        params = to_pixel_params(problem, result.state.bias)
        out.update(write_image_table(alg, parameters, context, problem, result, params))
        out.update(write_residuals(alg, parameters, context, feedback, block, result))
    finally:
        points.wait_closed()
    log_result(feedback, problem, result, acc,
               run_core(accuracy_by_part, problem, result.state, lost))
    if result.converged or force:
        out.update(write_refined_rpcs(alg, parameters, context, feedback, problem, params))
    out.update(write_report_file(alg, parameters, context, feedback, block, result, acc))
    out.update(result_numbers(block, result, acc))
    return out


def check_solution(feedback, result, force):
    """Stop a diverged run unless ``force``; say loudly that a run did not
    converge."""
    if result.status == Status.DIVERGED and not force:
        raise QgsProcessingException(tr(
            "The {} adjustment diverged ({}); nothing was written. Likely causes: a flat or "
            "poor DEM under a block whose rays converge (the planar methods take every "
            "height from the DEM), or gross errors in the measurements or GCPs. Remedy: the "
            "adaptive method (Method: Adaptive), which weighs the DEM against the rays; "
            "check the DEM and the measurements. Write the outputs anyway with "
            "FORCE_OUTPUT.").format(result.method, result.reason))
    if not result.converged:
        feedback.reportError(tr(
            "The {} adjustment did NOT converge: {}. Its results are not a solution{}.").format(
                result.method, result.reason,
                "" if force else "; no refined RPCs are written (FORCE_OUTPUT writes them)"),
            False)


def _role_names(problem):
    """The role of every point, as the tables write it: GCPs from a
    reference image are ``reference``."""
    ref = problem.is_reference().tolist()
    return ["reference" if r else ROLE_NAMES[Role(v)] for v, r in zip(problem.role.tolist(), ref)]


def write_points(alg, parameters, context, feedback, block, result, acc, lost):
    """The adjusted points (PointZ, EPSG:4326, h above the WGS84
    ellipsoid), their check-point errors ``acc`` (UTM metres), status
    "not located" where ``lost`` (bool (P,), accuracy.not_located), and the
    points the intake left out. Returns (destination, writer): the writer
    holds the only reference to the sink and closes the file in its own
    thread (a GeoPackage builds its spatial index then) while the other
    tables are written; the file is complete at ``writer.wait_closed()``."""
    problem, state = block.problem, result.state
    chk_index = {p: k for k, p in enumerate(acc.point_ids.tolist())}
    prms = per_point_rms(problem, result.residuals)
    n_img = problem.images_of_point()
    fields = make_fields(POINT_FIELDS)
    sink, dest = output_sink(alg, parameters, OUTPUT_POINTS, context, fields, WKB_POINTZ,
                             wgs84())
    one_view = set(block.intake.one_view_checks)
    source = height_source(problem, result)
    role_of = _role_names(problem)
    lon, lat, h = state.lon.tolist(), state.lat.tolist(), state.h.tolist()
    none3 = [None, None, None]
    sig_rows = result.point_sigma[:, :3].tolist() if result.point_sigma is not None else None
    share_of = result.dem_share.tolist() if result.dem_share is not None else None
    points = BatchWriter(sink, tr("the adjusted points"), fields, close_in_background=True,
                         destination=dest)
    del sink
    with points as writer:
        for k, (pid, n_k, rms_k) in enumerate(zip(problem.point_ids.tolist(), n_img.tolist(),
                                                  prms.tolist())):
            c = chk_index.get(pid)
            vals = [pid, role_of[k], lon[k], lat[k], h[k], n_k, rms_k]
            vals += sig_rows[k] if sig_rows is not None else none3
            vals += [float(acc.dx[c]), float(acc.dy[c]), float(acc.dh[c])] \
                if c is not None else none3
            vals += [source[k], share_of[k] if share_of is not None else None,
                     NOT_LOCATED if lost[k] else ONE_VIEW_ON_DEM if pid in one_view
                     else ADJUSTED]
            if writer.add(point_feature(fields, lon[k], lat[k], h[k], vals, writer.feature())):
                stop_if_cancelled(feedback, "writing the adjusted points")
        for pid, role, xyz, status in left_out_points(block.intake, block.reference):
            vals = [pid, role] + [float(v) if np.isfinite(v) else None for v in xyz] + [0] \
                + [None] * 9 + [status]
            writer.add(point_feature(fields, *xyz, vals, writer.feature()))
    return dest, points


def left_out_points(intake, reference=frozenset()):
    """(point_id, role, (lon, lat, h), status) of the points the intake
    left out: surveyed points without a measurement (at their surveyed
    position; GCPs in ``reference`` as ``reference``) and tie points seen
    in one image (no position)."""
    out = [(p, "reference" if p in reference and role == "control" else role, xyz, status)
           for p, (role, xyz, status) in sorted(intake.ignored_points.items())]
    lonely = intake.source.point_id[intake.status == EXCLUDED_ONE_VIEW]
    nan = (float("nan"),) * 3
    out += [(p, "tie", nan, EXCLUDED_ONE_VIEW) for p in sorted(set(lonely.tolist()))]
    return out


def style_points(context, destination, state, acc):
    """Have QGIS style the adjusted points when it loads them: coloured by
    role, check points with their error arrows."""
    if not context.willLoadLayerOnCompletion(destination):
        return
    from ..core.products.report import block_arrow_exaggeration
    from .styles import PointsStyler

    # Without check points there is no error to scale: a factor made
    # from a zero error read "check x1e+07" in the legend.
    exaggeration = block_arrow_exaggeration(state.lon, state.lat, acc.dx, acc.dy) \
        if acc.n else None
    set_post_processor(context, destination, PointsStyler(exaggeration))


def write_image_table(alg, parameters, context, problem, result, params):
    """The image parameters e0..f2 (``params``, pixels and pixels per pixel)
    with their sigmas, RMS and number of measurements, one row per image."""
    fields, sink, dest = table_sink(alg, parameters, OUTPUT_IMAGES, context, IMAGE_FIELDS)
    if sink is None:
        return {}
    img_rms, img_n = per_image_rms(problem, result.residuals, ~result.flagged)
    bs = result.bias_sigma
    for j, iid in enumerate(problem.image_ids):
        f = QgsFeature(fields)
        sig_px = _sigma_pixels(problem, j, bs) if bs is not None else [None] * 6
        f.setAttributes([iid] + [float(v) for v in params[j]] + sig_px
                        + [float(img_rms[j]), int(img_n[j]), int(result.converged)])
        add_feature(sink, f, tr("the image parameters"), dest)
    return {OUTPUT_IMAGES: dest}


def _sigma_pixels(problem, j, bias_sigma):
    """Sigmas of e0..f2 in pixels and pixels per pixel (linear terms scaled;
    the shift sigma is that of the image centre)."""
    _, s_h, _, l_h = bias_frame(problem.rpcs[j])
    s = bias_sigma[j]
    out = []
    for k0 in (0, 3):
        out += [float(s[k0]), float(s[k0 + 1] / s_h), float(s[k0 + 2] / l_h)]
    return [None if not np.isfinite(v) else v for v in out]


def write_residuals(alg, parameters, context, feedback, block, result):
    """One row per measurement: its residuals (pixels), standardised
    residual, blunder flags and intake status, the measurements the intake
    left out included."""
    fields, sink, dest = table_sink(alg, parameters, OUTPUT_RESIDUALS, context,
                                    RESIDUAL_FIELDS)
    if sink is None:
        return {}
    problem = block.problem
    r = result.residuals
    named, amb = result.named(), result.unresolved()
    row_status = block.intake.row_status()
    # One row per measurement (10^6 on large blocks): whole columns
    # gathered by numpy, the rows zipped in C.
    pids = np.asarray(problem.point_ids, dtype=object)
    images = np.asarray(problem.image_ids, dtype=object)
    role_col = np.asarray(_role_names(problem), dtype=object)
    status = [row_status.get(row, USED) for row in problem.obs_row.tolist()]
    rows = zip(pids[problem.obs_point].tolist(), images[problem.obs_image].tolist(),
               role_col[problem.obs_point].tolist(), problem.sample.tolist(),
               problem.line.tolist(), r[:, 0].tolist(), r[:, 1].tolist(),
               result.std_residual.tolist(), named.astype(int).tolist(),
               amb.astype(int).tolist(), status)
    with BatchWriter(sink, tr("the residuals"), fields, destination=dest) as writer:
        for row in rows:
            f = writer.feature()
            f.setAttributes(list(row))
            if writer.add(f):
                stop_if_cancelled(feedback, "writing the residuals")
        for row in _left_out_measurements(block.intake, block.reference):
            f = writer.feature()
            f.setAttributes(row)
            writer.add(f)
    return {OUTPUT_RESIDUALS: dest}


def _left_out_measurements(intake, reference=frozenset()):
    """The residual rows (no residuals) of the measurements the intake left
    out, with their status; GCPs in ``reference`` (from a reference image)
    as ``reference``, as the adjusted ones."""
    roles = {p: "control" for p in intake.control}
    roles.update({p: "check" for p in intake.check})
    roles.update({p: v[0] for p, v in intake.ignored_points.items()})
    roles.update({p: "reference" for p, r in roles.items() if r == "control" and p in reference})
    src = intake.source
    for k in np.nonzero(~np.isin(intake.status, list(KEPT)))[0]:
        pid = str(src.point_id[k])
        yield [pid, str(src.image_id[k]), roles.get(pid, "tie"), float(src.sample[k]),
               float(src.line[k]), None, None, None, None, None, str(intake.status[k])]


def log_result(feedback, problem, result, acc, by_part=()):
    """The possible blunders, every warning once with its count, and the
    solution's figures, in the log: the check points' accuracy ``acc``, and
    that of each connected part, ``by_part`` ((Part, CheckAccuracy) pairs,
    accuracy.accuracy_by_part)."""
    for i in np.nonzero(result.named())[0][:50]:
        p = problem.obs_point[i]
        feedback.pushWarning(tr(
            "Possible blunder: point '{}' in image '{}' (row {}), residual {:.1f} px").format(
                problem.point_ids[p], problem.image_ids[problem.obs_image[i]],
                problem.obs_row[i], float(np.hypot(*result.residuals[i]))))
    counts = {}
    for w in result.warnings:
        counts[w] = counts.get(w, 0) + 1
    for w, n in counts.items():
        feedback.pushWarning(w if n == 1 else f"{w} ({n} times)")
    feedback.pushInfo(tr("{}: {}; {} iterations in all; sigma0 {:.3f}").format(
        result.method, result.reason, result.iterations, result.sigma0))
    if result.sigma_px is not None:
        feedback.pushInfo(tr(
            "Estimated sigmas: tie-point measurements {:.3f} px, DEM heights {:.2f} m").format(
                result.sigma_px, result.sigma_dem))
    corr = result.dem_correction
    if corr is not None:
        feedback.pushInfo(tr(
            "DEM correction from {} GCP heights: offset {:.2f} ± {:.2f} m, applied {:.2f} m"
        ).format(corr.n_gcp, corr.estimate[0], corr.sigma[0], corr.applied[0]))
    if acc.n:
        feedback.pushInfo(tr(
            "Check points ({}{}): RMS X {:.3f} m, Y {:.3f} m, plane {:.3f} m, height {:.3f} m "
            "(UTM EPSG:{})").format(acc.n, tr("; {} not located, not scored").format(
                len(acc.not_located)) if acc.not_located else "", acc.rms_x, acc.rms_y,
                acc.rms_plane, acc.rms_z, acc.epsg))
    for part, a in by_part:
        feedback.pushInfo(tr(
            "Check points of the block's {}: {}, RMS plane {:.3f} m, height {:.3f} m{}").format(
                part.label(), a.n, a.rms_plane, a.rms_z,
                "" if part.n_control else tr(" (no GCP in this part)")))


def write_refined_rpcs(alg, parameters, context, feedback, problem, params):
    """The refined RPCs (<image id>.vrt and _RPC.TXT) with the bias
    correction ``params`` folded in, in OUTPUT_RPC_FOLDER."""
    if parameters.get(OUTPUT_RPC_FOLDER) in (None, ""):
        return {}
    folder = alg.parameterAsString(parameters, OUTPUT_RPC_FOLDER, context)
    if not folder:
        return {}
    stop_if_cancelled(feedback, "before the refined RPCs")
    os.makedirs(folder, exist_ok=True)
    write_refined(dict(zip(problem.image_ids, problem.rpcs)),
                  dict(zip(problem.image_ids, params.tolist())), folder, feedback)
    return {OUTPUT_RPC_FOLDER: folder}


def write_report_file(alg, parameters, context, feedback, block, result, acc):
    """The HTML report of the run (OUTPUT_REPORT), with the check-point
    accuracy ``acc`` of the log."""
    if parameters.get(OUTPUT_REPORT) in (None, ""):
        return {}
    report = alg.parameterAsFileOutput(parameters, OUTPUT_REPORT, context)
    if not report:
        return {}
    stop_if_cancelled(feedback, "before the report")
    from ..core.geometry.angles import intersection_angles
    from ..core.products.report import write_report
    problem = block.problem
    angles = run_core(intersection_angles, dict(zip(problem.image_ids, problem.rpcs)),
                      problem.point_ids[problem.obs_point],
                      np.array(problem.image_ids)[problem.obs_image],
                      problem.sample, problem.line,
                      progress=lambda _: feedback is not None and feedback.isCanceled())
    try:
        run_core(write_report, report, problem, result, angles,
                 title=tr("Block adjustment report: {}").format(result.method),
                 dem_name=raster_source(alg, parameters, DEM, context),
                 data=block.intake.anomalies, accuracy=acc)
    except OSError as exc:
        # A failed write or close names no file by itself.
        raise OSError(exc.errno, exc.strerror, exc.filename or report) from None
    return {OUTPUT_REPORT: report}


def result_numbers(block, result, acc):
    """The numbers of RESULT_KEYS (metres, pixels; None where undefined)."""
    def num(v):
        return float(v) if np.isfinite(v) else None
    kept = ~result.flagged
    return {"RMS_X": num(acc.rms_x), "RMS_Y": num(acc.rms_y),
            "RMS_PLANE": num(acc.rms_plane), "RMS_Z": num(acc.rms_z),
            "MAX_PLANE": num(acc.max_plane), "MAX_Z": num(acc.max_z), "N_CHECK": acc.n,
            "ITERATIONS": result.iterations, "CONVERGED": int(result.converged),
            "RMS_PX": float(np.sqrt(np.mean(result.residuals[kept] ** 2)))
            if kept.any() else None,
            "RMS_PX_ALL": float(np.sqrt(np.mean(result.residuals ** 2))),
            "N_ANOMALIES": len(block.intake.anomalies),
            "SIGMA0": float(result.sigma0), "N_FLAGGED": int(result.flagged.sum()),
            "DEM_BIAS_M": float(result.state.dem_bias[0]),
            "SIGMA_PX": result.sigma_px if result.sigma_px is not None
            else float(result.sigma0 * block.problem.sigmas.image_tp),
            "SIGMA_DEM_M": result.sigma_dem}
