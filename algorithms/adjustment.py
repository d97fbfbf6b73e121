"""Shared parts of the adjustment algorithms: inputs (GCPs, check points,
sigmas, thresholds), the problem, and the three output layers."""

import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsCoordinateTransform, QgsCsException,
                       QgsFeature, QgsFeatureSink, QgsProcessingException,
                       QgsProcessingOutputNumber, QgsProcessingParameterBoolean,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterFeatureSource, QgsProcessingParameterField,
                       QgsProcessingParameterFileDestination,
                       QgsProcessingParameterFolderDestination, QgsProcessingParameterNumber)

from ..core.adjust.result import Status, height_source
from ..core.data.block import (PARAM_NAMES, BiasModel, Role, Sigmas, bias_frame, build_problem,
                               supported_bias_model, to_pixel_params)
from ..core.data.intake import (ADJUSTED, EXCLUDED_ONE_VIEW, ONE_VIEW_ON_DEM, USED, USED_OUTSIDE,
                                admit)
from ..core.products.accuracy import check_accuracy, per_image_rms, per_point_rms
from .base import RpcBlockAlgorithm
from .compat import (FIELD_ANY, FLAG_ADVANCED, NUMBER_DOUBLE, NUMBER_INTEGER, SOURCE_VECTOR_POINT,
                     WKB_NOGEOMETRY, WKB_POINTZ)
from .layers import BatchWriter, find_field, id_text, make_fields, point_feature, read_dem, wgs84

ROLE_NAMES = {Role.CONTROL: "control", Role.CHECK: "check", Role.TIE: "tie"}
BIAS_MODELS = [BiasModel.SHIFT, BiasModel.SHIFT_DRIFT, BiasModel.AFFINE]

POINT_FIELDS = (("point_id", "str"), ("role", "str"), ("lon", "float"), ("lat", "float"),
                ("h", "float"), ("n_images", "int"), ("rms_px", "float"),
                ("sigma_e_m", "float"), ("sigma_n_m", "float"), ("sigma_h_m", "float"),
                ("dx_m", "float"), ("dy_m", "float"), ("dh_m", "float"),
                ("height_source", "str"), ("dem_share", "float"), ("status", "str"))
IMAGE_FIELDS = (("image_id", "str"),) + tuple((n, "float") for n in PARAM_NAMES) + tuple(
    (f"sigma_{n}", "float") for n in PARAM_NAMES) + (("rms_px", "float"), ("n_measurements", "int"),
                                                      ("converged", "int"))
RESIDUAL_FIELDS = (("point_id", "str"), ("image_id", "str"), ("role", "str"), ("sample", "float"),
                   ("line", "float"), ("v_sample_px", "float"), ("v_line_px", "float"),
                   ("std_residual", "float"), ("flagged", "int"), ("unresolved", "int"),
                   ("status", "str"))


class AdjustmentAlgorithm(RpcBlockAlgorithm):
    """Base of planar, L1, bundle and geoposition."""

    GCPS = "GCPS"
    GCP_ID_FIELD = "GCP_ID_FIELD"
    GCP_HEIGHT_FIELD = "GCP_HEIGHT_FIELD"
    CHECKPOINTS = "CHECKPOINTS"
    CHECK_ID_FIELD = "CHECK_ID_FIELD"
    CHECK_HEIGHT_FIELD = "CHECK_HEIGHT_FIELD"
    DEM_SIGMA = "DEM_SIGMA"
    BIAS_MODEL = "BIAS_MODEL"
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
    OUTPUT_POINTS = "OUTPUT_POINTS"
    OUTPUT_IMAGES = "OUTPUT_IMAGES"
    OUTPUT_RESIDUALS = "OUTPUT_RESIDUALS"
    OUTPUT_RPC_FOLDER = "OUTPUT_RPC_FOLDER"
    RPC_FOLDERS = ("OUTPUT_RPC_FOLDER",)
    OUTPUT_REPORT = "OUTPUT_REPORT"
    STRICT = "STRICT"
    FORCE_OUTPUT = "FORCE_OUTPUT"
    RESULT_KEYS = ("RMS_X", "RMS_Y", "RMS_PLANE", "RMS_Z", "MAX_PLANE", "MAX_Z", "N_CHECK",
                   "ITERATIONS", "CONVERGED", "RMS_PX", "RMS_PX_ALL", "SIGMA0", "N_FLAGGED",
                   "DEM_BIAS_M", "SIGMA_PX", "SIGMA_DEM_M", "N_ANOMALIES")

    # ------------------------------------------------------------- inputs
    def add_point_layers(self):
        for layer, id_key, h_key, label, short in (
                (self.GCPS, self.GCP_ID_FIELD, self.GCP_HEIGHT_FIELD, "Ground control points", "GCP"),
                (self.CHECKPOINTS, self.CHECK_ID_FIELD, self.CHECK_HEIGHT_FIELD, "Check points",
                 "Check point")):
            p = QgsProcessingParameterFeatureSource(layer, self.tr(label),
                                                    types=[SOURCE_VECTOR_POINT], optional=True)
            p.setHelp(self.tr("Point layer in any CRS; heights in metres above the WGS84 "
                              "ellipsoid, from the height field or, when it is empty, the "
                              "geometry's Z."))
            self.addParameter(p)
            self.addParameter(QgsProcessingParameterField(
                id_key, self.tr(short + " id field"), defaultValue="point_id",
                parentLayerParameterName=layer, type=FIELD_ANY, optional=True))
            self.addParameter(QgsProcessingParameterField(
                h_key, self.tr(short + " height field (empty: geometry Z)"),
                defaultValue="height", parentLayerParameterName=layer, type=FIELD_ANY,
                optional=True))

    def add_model_parameters(self, with_dem_sigma=True):
        if with_dem_sigma:
            sigma = QgsProcessingParameterNumber(
                self.DEM_SIGMA, self.tr("DEM height sigma (metres)"), type=NUMBER_DOUBLE,
                defaultValue=5.0, minValue=1e-3)
            sigma.setHelp(self.tr("Standard deviation of the DEM's heights; the adaptive "
                                  "method estimates it and starts from this value."))
            self.addParameter(sigma)
        self.addParameter(QgsProcessingParameterEnum(
            self.BIAS_MODEL, self.tr("Bias model per image"),
            options=[self.tr("Shift (e0, f0)"), self.tr("Shift and drift (e0, e2, f0, f2)"),
                     self.tr("Affine (e0, e1, e2, f0, f1, f2)")], defaultValue=2))
        for key, label, default in (
                (self.SIGMA_TP, "Tie point measurement sigma (pixels)", 0.5),
                (self.SIGMA_GCP_IMAGE, "GCP and check point measurement sigma (pixels)", 0.5),
                (self.SIGMA_GCP_PLANE, "GCP planimetric sigma (metres)", 0.1),
                (self.SIGMA_GCP_HEIGHT, "GCP height sigma (metres)", 0.2),
                (self.SIGMA_BIAS, "Prior sigma of the shifts e0, f0 (pixels)", 10.0),
                (self.SIGMA_BIAS_LINEAR,
                 "Prior sigma of the linear terms (pixels at the image edge)", 2.0)):
            p = QgsProcessingParameterNumber(key, self.tr(label), type=NUMBER_DOUBLE,
                                             defaultValue=default, minValue=1e-6)
            p.setFlags(p.flags() | FLAG_ADVANCED)
            self.addParameter(p)
        for key, label, default, kind in (
                (self.MAX_ITERATIONS, "Maximum iterations", 30, NUMBER_INTEGER),
                (self.TOL_PLANE, "Convergence threshold, point corrections (metres)", 1e-3,
                 NUMBER_DOUBLE),
                (self.TOL_HEIGHT, "Convergence threshold, height changes (metres)", 1e-3,
                 NUMBER_DOUBLE)):
            p = QgsProcessingParameterNumber(key, self.tr(label), type=kind, defaultValue=default,
                                             minValue=1e-9 if kind == NUMBER_DOUBLE else 1,
                                             maxValue=1e9 if kind == NUMBER_DOUBLE else 10000)
            p.setFlags(p.flags() | FLAG_ADVANCED)
            self.addParameter(p)
        p = QgsProcessingParameterBoolean(self.PRECISION, self.tr(
            "Compute a-posteriori precision (sigmas of parameters and points)"), defaultValue=True)
        p.setFlags(p.flags() | FLAG_ADVANCED)
        self.addParameter(p)
        p = QgsProcessingParameterBoolean(self.FORCE_OUTPUT, self.tr(
            "Write the outputs of a run that diverged or did not converge (refined RPCs "
            "included)"), defaultValue=False)
        p.setFlags(p.flags() | FLAG_ADVANCED)
        self.addParameter(p)
        p = QgsProcessingParameterBoolean(self.STRICT, self.tr(
            "Strict: stop on any data anomaly (duplicates, one-image tie points, unmeasured "
            "GCPs, images without measurements...) instead of warning and going on"),
            defaultValue=False)
        p.setFlags(p.flags() | FLAG_ADVANCED)
        self.addParameter(p)

    def add_outputs(self):
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_POINTS, self.tr("Adjusted points")))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_IMAGES, self.tr("Image parameters"), optional=True))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT_RESIDUALS, self.tr("Residuals per measurement"), optional=True))
        rpc = QgsProcessingParameterFolderDestination(
            self.OUTPUT_RPC_FOLDER, self.tr("Folder for refined RPCs (VRT and _RPC.TXT)"),
            optional=True, createByDefault=True)
        self.addParameter(rpc)
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_REPORT, self.tr("HTML report"), fileFilter="HTML files (*.html)",
            optional=True, createByDefault=True))
        for key in self.RESULT_KEYS:
            self.addOutput(QgsProcessingOutputNumber(key, key))

    # ---------------------------------------------------------- reading
    def read_surveyed(self, parameters, layer_key, id_key, h_key, context, feedback=None):
        """point_id -> (lon, lat, h) of a GCP or check point layer (EPSG:4326,
        metres above the ellipsoid)."""
        source = self.parameterAsSource(parameters, layer_key, context)
        if source is None:
            return {}
        id_field = self.parameterAsString(parameters, id_key, context) or "point_id"
        h_field = self.parameterAsString(parameters, h_key, context)
        names = source.fields().names()
        id_field = find_field(names, id_field, "point id", layer_key, feedback)
        if h_field:
            if parameters.get(h_key) in (None, "") and \
                    h_field.lower() not in [n.lower() for n in names]:
                h_field = ""     # default name absent: use the geometry's Z
            else:
                h_field = find_field(names, h_field, "height", layer_key, feedback)
        crs = source.sourceCrs()
        if not crs.isValid():
            raise QgsProcessingException(f"The {layer_key} layer has no valid CRS.")
        xform = QgsCoordinateTransform(crs, wgs84(), context.transformContext())
        out = {}
        twice = []
        for f in source.getFeatures():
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
            if pid in out:
                if np.allclose(out[pid], (p.x(), p.y(), h), rtol=0.0, atol=1e-9):
                    twice.append(pid)
                    continue
                raise QgsProcessingException(f"{layer_key}: point id '{pid}' appears twice with "
                                             "different coordinates.")
            out[pid] = (p.x(), p.y(), h)
        if twice and feedback is not None:
            feedback.pushWarning(f"{layer_key}: {len(twice)} point(s) given twice with the same "
                                 f"coordinates ({', '.join(twice[:5])}); each is used once.")
        return out

    def sigmas(self, parameters, context, dem_sigma=None):
        d = self.parameterAsDouble
        return Sigmas(image_tp=d(parameters, self.SIGMA_TP, context),
                      image_gcp=d(parameters, self.SIGMA_GCP_IMAGE, context),
                      gcp_plane=d(parameters, self.SIGMA_GCP_PLANE, context),
                      gcp_height=d(parameters, self.SIGMA_GCP_HEIGHT, context),
                      bias=d(parameters, self.SIGMA_BIAS, context),
                      bias_linear=d(parameters, self.SIGMA_BIAS_LINEAR, context),
                      dem=dem_sigma if dem_sigma is not None else
                      d(parameters, self.DEM_SIGMA, context))

    def read_problem(self, parameters, context, feedback):
        """Problem and DEM from the common inputs, through the intake policy
        (``self.intake`` keeps what it left out)."""
        with self.stage("reading the images"):
            models = self.image_models(parameters, context, feedback)
        with self.stage("reading the measurements"):
            meas = self.read_measurements(parameters, context, feedback, allow_duplicates=True)
        with self.stage("reading the GCPs and check points"):
            control = self.read_surveyed(parameters, self.GCPS, self.GCP_ID_FIELD,
                                         self.GCP_HEIGHT_FIELD, context, feedback)
            check = self.read_surveyed(parameters, self.CHECKPOINTS, self.CHECK_ID_FIELD,
                                       self.CHECK_HEIGHT_FIELD, context, feedback)
        strict = self.parameterAsBool(parameters, self.STRICT, context) \
            if self.parameterDefinition(self.STRICT) is not None else False
        with self.stage("intake"):
            intake = self.run_core(admit, models, meas, control, check, strict)
        self.intake = intake
        for message in intake.warnings():
            feedback.pushWarning(message)
        models, meas, control, check = intake.models, intake.meas, intake.control, intake.check
        with self.stage("reading the DEM"):
            dem = read_dem(self.parameterAsRasterLayer(parameters, self.DEM, context),
                           self.parameterAsEnum(parameters, self.DEM_VERTICAL, context))
        model = BIAS_MODELS[self.parameterAsEnum(parameters, self.BIAS_MODEL, context)]
        n_gcp = len(control)
        model, message = supported_bias_model(model, n_gcp)
        self.model_warnings = [message] if message else []
        if dem.vertical_note.startswith("DEM heights: the DEM has no vertical CRS"):
            self.model_warnings.append(dem.vertical_note)
        elif dem.vertical_note:
            feedback.pushInfo(dem.vertical_note)
        self.model_warnings += list(dem.notes)
        self.model_warnings += gcp_dem_warnings(control, dem, problem_sigma_dem(
            self, parameters, context))
        if dem.filled_cells:
            self.model_warnings.append(
                f"The DEM has holes: {dem.filled_cells} nodata cells enclosed by valid heights "
                "were interpolated (GDAL's fill from their rim); nodata at its edges is missing "
                "cover and stays so.")
        for m in self.model_warnings:
            feedback.pushWarning(m)
        with self.stage("building the problem"):
            problem = self.run_core(build_problem, models, meas, control, check, model,
                                    self.sigmas(parameters, context), allow_outside=True)
        feedback.pushInfo(self.tr(
            "{} images, {} points ({} GCPs, {} check points), {} measurements").format(
                problem.n_images, problem.n_points, len(control), len(check), problem.n_obs))
        return problem, dem

    def report_domain(self, problem, estimate, feedback):
        """Warnings (returned; shown and reported with the result's) about
        measurements whose ray meets the DEM far outside the RPC's normalised
        domain (the model extrapolates there)."""
        per = estimate.per_measurement
        messages = list(estimate.notes)
        for i in np.nonzero(per.outside_domain)[0][:20]:
            messages.append(self.tr(
                "Point '{}' in image '{}' lies far outside the RPC's domain (extrapolated "
                "model).").format(problem.point_ids[problem.obs_point[i]],
                                  problem.image_ids[problem.obs_image[i]]))
        return messages

    # ---------------------------------------------------------- writing
    def left_out_points(self):
        """(point_id, role, (lon, lat, h), status) of the points the intake
        left out: surveyed points without a measurement (at their surveyed
        position) and tie points seen in one image (no position)."""
        intake = getattr(self, "intake", None)
        if intake is None:
            return []
        out = [(p, role, xyz, status)
               for p, (role, xyz, status) in sorted(intake.ignored_points.items())]
        lonely = intake.source.point_id[intake.status == EXCLUDED_ONE_VIEW]
        nan = (float("nan"),) * 3
        out += [(p, "tie", nan, EXCLUDED_ONE_VIEW) for p in sorted(set(lonely.tolist()))]
        return out

    def table_sink(self, parameters, key, context, spec):
        """The optional table output ``key`` (no geometry) with the fields of
        ``spec``: (fields, sink, destination), all None when not asked for."""
        if parameters.get(key) is None:
            return None, None, None
        fields = make_fields(spec)
        sink, dest = self.output_sink(parameters, key, context, fields, WKB_NOGEOMETRY,
                                          QgsCoordinateReferenceSystem())
        return fields, sink, dest

    def write_outputs(self, parameters, context, feedback, problem, result):
        """Fill the three sinks and return the results dictionary.

        A diverged run stops with an error naming the likely cause and the
        remedy; a run that did not converge gets a loud warning and writes
        no refined RPCs; FORCE_OUTPUT writes everything anyway."""
        force = self.parameterDefinition(self.FORCE_OUTPUT) is not None and \
            self.parameterAsBool(parameters, self.FORCE_OUTPUT, context)
        if result.status == Status.DIVERGED and not force:
            raise QgsProcessingException(self.tr(
                "The {} adjustment diverged ({}); nothing was written. Likely causes: a flat or "
                "poor DEM under a block whose rays converge (the planar methods take every "
                "height from the DEM), or gross errors in the measurements or GCPs. Remedy: the "
                "adaptive method (Method: Adaptive), which weighs the DEM against the rays; "
                "check the DEM and the measurements. Write the outputs anyway with "
                "FORCE_OUTPUT.").format(result.method, result.reason))
        if not result.converged:
            feedback.reportError(self.tr(
                "The {} adjustment did NOT converge: {}. Its results are not a solution{}.").format(
                    result.method, result.reason,
                    "" if force else "; no refined RPCs are written (FORCE_OUTPUT writes them)"),
                False)
        state = result.state
        acc = check_accuracy(problem, state)
        chk_index = {p: k for k, p in enumerate(acc.point_ids.tolist())}
        prms = per_point_rms(problem, result.residuals)
        n_img = problem.images_of_point()
        fields = make_fields(POINT_FIELDS)
        sink, dest_points = self.output_sink(parameters, self.OUTPUT_POINTS, context, fields,
                                                 WKB_POINTZ, wgs84())
        sig = result.point_sigma
        intake = getattr(self, "intake", None)
        one_view = set(intake.one_view_checks) if intake is not None else set()
        source = height_source(problem, result)
        share = result.dem_share
        role_of = [ROLE_NAMES[Role(v)] for v in problem.role.tolist()]
        lon, lat, h = state.lon.tolist(), state.lat.tolist(), state.h.tolist()
        none3 = [None, None, None]
        sig_rows = sig[:, :3].tolist() if sig is not None else None
        share_of = share.tolist() if share is not None else None
        points = BatchWriter(sink, self.tr("the adjusted points"), fields,
                             close_in_background=True)
        # The writer holds the only reference: the file closes in its thread
        # (a GeoPackage builds its spatial index then) while the other tables
        # are written, and is complete at wait_closed below.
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
                         ONE_VIEW_ON_DEM if pid in one_view else ADJUSTED]
                if writer.add(point_feature(fields, lon[k], lat[k], h[k], vals,
                                            writer.feature())):
                    self.stop_if_cancelled(feedback, "writing the adjusted points")
            for pid, role, xyz, status in self.left_out_points():
                vals = [pid, role] + [float(v) if np.isfinite(v) else None for v in xyz] + [0] \
                    + [None] * 9 + [status]
                writer.add(point_feature(fields, *xyz, vals, writer.feature()))
        out = {self.OUTPUT_POINTS: dest_points}
        if context.willLoadLayerOnCompletion(dest_points):
            from ..core.products.report import block_arrow_exaggeration
            from .styles import PointsStyler

            # Without check points there is no error to scale: a factor made
            # from a zero error read "check x1e+07" in the legend.
            exaggeration = block_arrow_exaggeration(state.lon, state.lat, acc.dx, acc.dy) \
                if acc.n else None
            # The styler must outlive this call: QGIS runs it after the algorithm.
            AdjustmentAlgorithm._styler = PointsStyler(exaggeration)
            context.layerToLoadOnCompletionDetails(dest_points).setPostProcessor(
                AdjustmentAlgorithm._styler)
        try:
            img_rms, img_n = per_image_rms(problem, result.residuals, ~result.flagged)
            params = to_pixel_params(problem, state.bias)
            fields, sink, dest = self.table_sink(parameters, self.OUTPUT_IMAGES, context,
                                                 IMAGE_FIELDS)
            if sink is not None:
                bs = result.bias_sigma
                for j, iid in enumerate(problem.image_ids):
                    f = QgsFeature(fields)
                    sig_px = _sigma_pixels(problem, j, bs) if bs is not None else [None] * 6
                    f.setAttributes([iid] + [float(v) for v in params[j]] + sig_px
                                    + [float(img_rms[j]), int(img_n[j]), int(result.converged)])
                    sink.addFeature(f, QgsFeatureSink.Flag.FastInsert)
                out[self.OUTPUT_IMAGES] = dest
                del sink
            fields, sink, dest = self.table_sink(parameters, self.OUTPUT_RESIDUALS, context,
                                                 RESIDUAL_FIELDS)
            if sink is not None:
                r = result.residuals
                named, amb = result.named(), result.unresolved()
                row_status = intake.row_status() if intake is not None else {}
                # One row per measurement (10^6 on large blocks): whole columns
                # gathered by numpy, the rows zipped in C.
                pids = np.asarray(problem.point_ids, dtype=object)
                images = np.asarray(problem.image_ids, dtype=object)
                role_col = np.asarray(role_of, dtype=object)
                status = [row_status.get(row, USED) for row in problem.obs_row.tolist()]
                rows = zip(pids[problem.obs_point].tolist(), images[problem.obs_image].tolist(),
                           role_col[problem.obs_point].tolist(), problem.sample.tolist(),
                           problem.line.tolist(), r[:, 0].tolist(), r[:, 1].tolist(),
                           result.std_residual.tolist(), named.astype(int).tolist(),
                           amb.astype(int).tolist(), status)
                with BatchWriter(sink, self.tr("the residuals"), fields) as writer:
                    for row in rows:
                        f = writer.feature()
                        f.setAttributes(list(row))
                        if writer.add(f):
                            self.stop_if_cancelled(feedback, "writing the residuals")
                    if intake is not None:
                        roles = {p: "control" for p in intake.control}
                        roles.update({p: "check" for p in intake.check})
                        roles.update({p: v[0] for p, v in intake.ignored_points.items()})
                        src = intake.source
                        for k in np.nonzero(~np.isin(intake.status, list(KEPT)))[0]:
                            f = writer.feature()
                            pid = str(src.point_id[k])
                            f.setAttributes([pid, str(src.image_id[k]), roles.get(pid, "tie"),
                                             float(src.sample[k]), float(src.line[k]), None, None,
                                             None, None, None, str(intake.status[k])])
                            writer.add(f)
                out[self.OUTPUT_RESIDUALS] = dest
                # A sink's file is complete only once the sink is released:
                # release each one before going on (a GeoPackage otherwise stays
                # without its table when the report takes long enough).
                del sink
        finally:
            points.wait_closed()
        for i in np.nonzero(result.named())[0][:50]:
            p = problem.obs_point[i]
            feedback.pushWarning(self.tr(
                "Possible blunder: point '{}' in image '{}' (row {}), residual {:.1f} px").format(
                    problem.point_ids[p], problem.image_ids[problem.obs_image[i]],
                    problem.obs_row[i], float(np.hypot(*result.residuals[i]))))
        result = result.with_warnings(first=getattr(self, "model_warnings", []))
        # Each warning once, with its count.
        counts = {}
        for w in result.warnings:
            counts[w] = counts.get(w, 0) + 1
        for w, n in counts.items():
            feedback.pushWarning(w if n == 1 else f"{w} ({n} times)")
        feedback.pushInfo(self.tr("{}: {}; {} iterations in all; sigma0 {:.3f}").format(
            result.method, result.reason, result.iterations, result.sigma0))
        if result.sigma_px is not None:
            feedback.pushInfo(self.tr(
                "Estimated sigmas: tie-point measurements {:.3f} px, DEM heights {:.2f} m").format(
                    result.sigma_px, result.sigma_dem))
        corr = result.dem_correction
        if corr is not None:
            feedback.pushInfo(self.tr(
                "DEM correction from {} GCP heights: offset {:.2f} ± {:.2f} m, applied {:.2f} m"
            ).format(corr.n_gcp, corr.estimate[0], corr.sigma[0], corr.applied[0]))
        if acc.n:
            feedback.pushInfo(self.tr(
                "Check points ({}): RMS X {:.3f} m, Y {:.3f} m, plane {:.3f} m, height {:.3f} m "
                "(UTM EPSG:{})").format(acc.n, acc.rms_x, acc.rms_y, acc.rms_plane, acc.rms_z,
                                        acc.epsg))

        rpc_folder = self.parameterAsString(parameters, self.OUTPUT_RPC_FOLDER, context) \
            if parameters.get(self.OUTPUT_RPC_FOLDER) not in (None, "") else ""
        if rpc_folder and (result.converged or force):
            self.stop_if_cancelled(feedback, "before the refined RPCs")
            import os

            from .exportrpc import write_refined
            os.makedirs(rpc_folder, exist_ok=True)
            write_refined(self, dict(zip(problem.image_ids, problem.rpcs)),
                          dict(zip(problem.image_ids, params.tolist())), rpc_folder, feedback)
            out[self.OUTPUT_RPC_FOLDER] = rpc_folder

        report = self.parameterAsFileOutput(parameters, self.OUTPUT_REPORT, context) \
            if parameters.get(self.OUTPUT_REPORT) not in (None, "") else ""
        if report:
            self.stop_if_cancelled(feedback, "before the report")
            from ..core.geometry.angles import intersection_angles
            from ..core.products.report import write_report
            angles = self.run_core(intersection_angles,
                                   dict(zip(problem.image_ids, problem.rpcs)),
                                   problem.point_ids[problem.obs_point],
                                   np.array(problem.image_ids)[problem.obs_image],
                                   problem.sample, problem.line,
                                   progress=lambda _: feedback is not None and feedback.isCanceled())
            dem_layer = self.parameterAsRasterLayer(parameters, self.DEM, context)
            self.run_core(write_report, report, problem, result, angles,
                          title=self.tr("Block adjustment report: {}").format(result.method),
                          dem_name=dem_layer.source() if dem_layer else "",
                          data=intake.anomalies if intake is not None else ())
            out[self.OUTPUT_REPORT] = report

        def num(v):
            return float(v) if np.isfinite(v) else None
        out.update({"RMS_X": num(acc.rms_x), "RMS_Y": num(acc.rms_y),
                    "RMS_PLANE": num(acc.rms_plane), "RMS_Z": num(acc.rms_z),
                    "MAX_PLANE": num(acc.max_plane), "MAX_Z": num(acc.max_z), "N_CHECK": acc.n,
                    "ITERATIONS": result.iterations, "CONVERGED": int(result.converged),
                    "RMS_PX": float(np.sqrt(np.mean(result.residuals[~result.flagged] ** 2)))
                    if (~result.flagged).any() else None,
                    "RMS_PX_ALL": float(np.sqrt(np.mean(result.residuals ** 2))),
                    "N_ANOMALIES": len(intake.anomalies) if intake is not None else 0,
                    "SIGMA0": float(result.sigma0), "N_FLAGGED": int(result.flagged.sum()),
                    "DEM_BIAS_M": float(state.dem_bias[0]),
                    "SIGMA_PX": result.sigma_px if result.sigma_px is not None
                    else float(result.sigma0 * problem.sigmas.image_tp),
                    "SIGMA_DEM_M": result.sigma_dem})
        return out



def problem_sigma_dem(alg, parameters, context):
    """DEM_SIGMA (metres) of an algorithm, or 5 m when it has none."""
    if alg.parameterDefinition(alg.DEM_SIGMA) is None:
        return 5.0
    return alg.parameterAsDouble(parameters, alg.DEM_SIGMA, context)


#: GCP heights that differ from the DEM by more than this many DEM sigmas
#: (and GCP_DEM_MIN metres) in the median point to units or the datum.
GCP_DEM_SIGMAS = 5.0
GCP_DEM_MIN = 10.0


def gcp_dem_warnings(control, dem, sigma_dem):
    """A loud warning when the GCP heights and the DEM (both metres above the
    ellipsoid) disagree far beyond DEM_SIGMA, naming the likely cause."""
    if not control:
        return []
    xyz = np.array(list(control.values()), dtype=float)
    hd = dem.sample(xyz[:, 0], xyz[:, 1])
    ok = np.isfinite(hd)
    if ok.sum() < 1:
        return []
    d = xyz[ok, 2] - hd[ok]
    med = float(np.median(d))
    if abs(med) <= max(GCP_DEM_SIGMAS * sigma_dem, GCP_DEM_MIN):
        return []
    hg, hdem = xyz[ok, 2], hd[ok]
    feet = 1.0 / 0.3048
    spread = float(np.median(np.abs(d - med))) + 1e-9

    def fits(a, b_):
        # Heights a and b_ agree (median absolute difference) much better
        # than GCPs and DEM do as given.
        return float(np.median(np.abs(a - b_))) < 0.5 * spread
    if hg.size >= 3 and fits(hg / feet, hdem):
        cause = "the GCP heights look like feet (3.28 times the DEM's)"
    elif hg.size >= 3 and fits(hg, hdem / feet):
        cause = "the DEM looks like feet (3.28 times the GCP heights)"
    elif abs(med) < 120.0:
        cause = ("a vertical datum mix-up: a geoid DEM read as ellipsoidal (choose DEM_VERTICAL) "
                 "or GCP heights above a geoid (they must be above the WGS84 ellipsoid)")
    else:
        cause = "the units or the height field of the GCPs, or the DEM itself"
    return [f"The GCP heights differ from the DEM by a median {med:+.1f} m over {int(ok.sum())} "
            f"GCPs, far beyond DEM_SIGMA ({sigma_dem:g} m). Likely cause: {cause}."]


#: Intake statuses of the measurements that enter the adjustment.
KEPT = (USED, USED_OUTSIDE)


def _sigma_pixels(problem, j, bias_sigma):
    """Sigmas of e0..f2 in pixels and pixels per pixel (linear terms scaled;
    the shift sigma is that of the image centre)."""
    _, s_h, _, l_h = bias_frame(problem.rpcs[j])
    s = bias_sigma[j]
    out = []
    for k0 in (0, 3):
        out += [float(s[k0]), float(s[k0 + 1] / s_h), float(s[k0 + 2] / l_h)]
    return [None if not np.isfinite(v) else v for v in out]

