"""L1 refinement (the seed paper's second estimator).

Starting from the planar result, the bias parameters and the 3D coordinates of
every point are refined by minimising the sum of absolute weighted residuals of

* every image measurement (weight 1 / sigma, pixels),
* a DEM height pseudo-observation for every point: h = DEM(lon, lat) + c, with
  c the block's DEM correction (offset, optionally tilt) estimated from the
  GCP heights, weight 1 / sigma_DEM. Heights are nearly unobservable under
  weak convergence; without this term an L1 solution lets them drift by tens
  of metres,
* the surveyed coordinates of the GCPs, and the priors of the bias parameters.

The problem is solved by sequential linearisation: each step is a linear
program (HiGHS) whose corrections are bounded by a trust region that starts at
the user's range and shrinks as the iteration converges; a step that does not
lower the true (non-linear) objective is rejected and the region shrunk.

The L1 solution of the image parameters and the DEM correction is the result
(the paper's estimator). Its points are then intersected by least squares
with those held (``L1Settings.intersect``): an L1 point of two images takes
a vertex that fits three or four of its observations exactly, which one
depending on the last digits of the partials, so its coordinates (and the
check-point accuracy) would jump by metres between equal optima. As an
option (``L1Settings.polish``) the L1 solution only serves to flag blunders
and to correct the DEM, and a final planar adjustment on the unflagged
measurements and the corrected DEM gives the reported coordinates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, List, Optional

import numpy as np
import scipy.sparse as sp

from .. import checks
from ..data.block import Problem, Role, State, apply_point_step, linearise
from ..errors import CancelledError, ConvergenceError
from ..geometry import detmath as dm
from ..geometry.dem import CorrectedDem, Dem
from ..geometry.geodesy import metres_per_degree
from .ipm import PointColumns
from .kernel import (FLAG_K, L1_FLAG_K, IterationSettings, PointModel, bias_priors, finish,
                     intersect_points, point_priors, standardised)
from .lp import LpSolver, solve_l1
from .normal import solve_step
from .planar import PlanarSettings, planar_adjustment
from .result import AdjustmentResult, Status
from .start import free_network


#: The L1 refinement's iteration: at most 25 linear programs (each a
#: sequential-linearisation step of the trust region).
L1_ITERATION = IterationSettings(max_iterations=25)


@dataclass(frozen=True)
class L1Settings:
    """Settings of the L1 refinement.

    Attributes
    ----------
    iteration : IterationSettings
        ``max_iterations`` counts linear programs (default
        :data:`L1_ITERATION`: 25; start from it, not from a plain
        ``IterationSettings()``, to change one value); ``tol_plane``,
        ``tol_height``, ``tol_bias`` bound the steps for convergence
        (metres, metres, pixels); ``precision``: covariances from the
        least-squares normal equations at the solution; ``huber_k`` is the
        polish's (``polish``); ``datum``: a free network (no GCP) keeps the
        vendor's datum: its programs do not hold it (on the TH-1-like nadir
        block they moved the check points by 2 m from the vendor's
        position), so the polish, whose planar adjustment carries the inner
        constraints, always follows there.
    bound_bias : float
        Initial trust region of the bias corrections (pixels).
    bound_plane, bound_height : float
        Initial trust region of the point corrections (metres). 20 m in
        planimetry: L1 moves some points well beyond a few metres from their
        planar positions, and a tighter start costs the large blocks one
        more program for the same solution.
    shrink : float
        Factor (between 0 and 1) applied to the trust region after an
        accepted step whose realised gain is below ``keep_region`` times the
        gain the linear program predicted (after a rejected step: 0.25).
    keep_region : float
        Agreement of realised and predicted gain above which an accepted
        step keeps the trust region: measured on the 1,000-image block, one
        program after another was limited by the region while the linear
        model was exact to 1e-5 (gains 73, 30, ... with a shrinking region).
    tol_objective : float
        Convergence threshold on the relative decrease of the objective in
        one step (0: the steps alone decide). L1 optima are seldom unique (a
        point in two images may move along a segment at equal cost), so the
        steps of successive programs may wander inside the optimal set while
        the objective no longer changes: measured on the TH-1-like block, 12
        programs to the step thresholds, the objective equal to 1e-9 after
        the second. Also the accuracy asked of the linear model: a step
        inside the trust region whose realised objective is within
        tol_objective of the program's ends the refinement (on the large
        blocks this saves a last program that would only prove it).
    estimate_dem_bias : bool
        Estimate a DEM height offset from the GCP heights.
    estimate_dem_tilt : bool
        Also estimate a DEM tilt (needs >= 3 GCPs).
    time_limit : float
        Seconds allowed to each linear program (infinity: no limit).
    solver : LpSolver
        Which solver takes the programs (:class:`lp.LpSolver`).
    min_gcps_dem_bias : int
        GCPs needed before the DEM offset is estimated (with fewer, the DEM's
        own correlated errors make the estimate worse than none).
    polish : bool
        After the L1 iterations, run the planar adjustment again on the
        measurements the L1 solution did not flag (its blunders out) and on
        the DEM corrected by the L1 estimate of its offset. L1 is robust, but
        with two to four images per point it is less efficient than least
        squares on clean data; the polish keeps its robustness and its DEM
        correction and gives least squares' efficiency. Off by default: the
        L1 solution is the seed paper's estimator.
    intersect : bool
        Without the polish, intersect every point by least squares with the
        L1 image parameters and DEM correction held: its measurements that
        L1 did not flag, its DEM height and its survey. A two-image tie point
        with a flagged measurement loses both (which one is wrong cannot be
        told; they are marked ambiguous).
    """

    iteration: IterationSettings = L1_ITERATION
    bound_bias: float = 2.0
    bound_plane: float = 20.0
    bound_height: float = 20.0
    shrink: float = 0.6
    tol_objective: float = 1e-6
    keep_region: float = 0.75
    estimate_dem_bias: bool = True
    estimate_dem_tilt: bool = False
    time_limit: float = 600.0
    solver: LpSolver = LpSolver.AUTO
    min_gcps_dem_bias: int = 6
    polish: bool = False
    intersect: bool = True

    def __post_init__(self):
        checks.instance(self, "iteration", IterationSettings)
        for name in ("bound_bias", "bound_plane", "bound_height"):
            checks.positive_number(self, name)
        checks.fraction(self, "shrink")
        checks.non_negative_number(self, "tol_objective")
        checks.non_negative_number(self, "keep_region")
        for name in ("estimate_dem_bias", "estimate_dem_tilt", "polish", "intersect"):
            checks.boolean(self, name)
        checks.positive_number(self, "time_limit", finite=False)
        checks.member(self, "solver", LpSolver)
        checks.positive_integer(self, "min_gcps_dem_bias")


class _Frame:
    """Block-centred metric frame (km) for the DEM tilt."""

    def __init__(self, lon, lat):
        self.lon0, self.lat0 = float(np.mean(lon)), float(np.mean(lat))
        self.mx, self.my = metres_per_degree(self.lat0)

    def km(self, lon, lat):
        return (lon - self.lon0) * self.mx / 1000.0, (lat - self.lat0) * self.my / 1000.0


def _dem_terms(frame, state, n_dem):
    """Design of the DEM correction for every point, shape (P, n_dem)."""
    e, n = frame.km(state.lon, state.lat)
    cols = [np.ones_like(e), e, n][:n_dem]
    return np.stack(cols, axis=1) if cols else np.zeros((e.size, 0))


def _dem_correction(Phi, state, n_dem):
    """DEM correction (metres) at every point, fixed summation order."""
    out = np.zeros(Phi.shape[0])
    for c in range(n_dem):
        out += Phi[:, c] * state.dem_bias[c]
    return out


def _objective(problem, dem, state, frame, n_dem, sigma):
    """True weighted L1 objective and its parts at ``state``."""
    lin = linearise(problem, state, jacobians=False)
    img = float(np.sum(np.abs(lin.r) / sigma[:, None]))
    Phi = _dem_terms(frame, state, n_dem)
    corr = _dem_correction(Phi, state, n_dem)
    hd = dem.sample(state.lon, state.lat) + corr
    dem_part = float(np.nansum(np.abs(hd - state.h))) / problem.sigmas.dem
    ctl = problem.role == Role.CONTROL
    mx, my = metres_per_degree(state.lat[ctl])
    plane, height = problem.control_sigmas()
    gcp = float(np.sum((np.abs((problem.survey[ctl, 0] - state.lon[ctl]) * mx)
                        + np.abs((problem.survey[ctl, 1] - state.lat[ctl]) * my)) / plane[ctl])
                + np.sum(np.abs(problem.survey[ctl, 2] - state.h[ctl]) / height[ctl]))
    active = list(problem.bias_model.active)
    prior = float(np.sum(np.abs(state.bias[:, active]) / problem.sigmas.bias_vector()[active]))
    return img + dem_part + gcp + prior


def l1_refinement(problem: Problem, dem: Dem, start: State, settings: L1Settings = L1Settings(),
                  progress: Optional[Callable[[float], bool]] = None,
                  exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """Refine ``start`` (normally the planar result) in the L1 sense.

    Returns
    -------
    AdjustmentResult
        ``state.dem_bias`` holds the estimated DEM offset (m) and tilt (m/km).
    """
    t_start = time.perf_counter()
    iteration = settings.iteration
    state = start.copy()
    P, I = problem.n_points, problem.n_images
    active = list(problem.bias_model.active)
    k = len(active)
    ctl = problem.role == Role.CONTROL
    n_gcp = int(ctl.sum())
    n_dem = 0
    if settings.estimate_dem_bias and n_gcp >= settings.min_gcps_dem_bias:
        n_dem = 3 if (settings.estimate_dem_tilt and n_gcp >= max(3, settings.min_gcps_dem_bias)) else 1
    frame = _Frame(state.lon, state.lat)
    sigma = problem.obs_sigma()
    if exclude is not None:
        sigma = np.where(exclude, np.inf, sigma)     # weight zero: left out
    nb, npnt = I * k, 3 * P
    bounds = np.r_[np.full(nb, settings.bound_bias),
                   np.tile([settings.bound_plane, settings.bound_plane, settings.bound_height], P),
                   np.full(n_dem, settings.bound_height)]
    floor = np.r_[np.full(nb, iteration.tol_bias),
                  np.tile([iteration.tol_plane, iteration.tol_plane, iteration.tol_height], P),
                  np.full(n_dem, iteration.tol_height)] * 0.1
    history: List[dict] = []
    warnings: List[str] = []
    f_cur = _objective(problem, dem, state, frame, n_dem, sigma)
    converged = False
    reason = f"iteration limit of {iteration.max_iterations} linear programs reached"
    lp_seconds = 0.0
    solver_used = ""
    for it in range(1, iteration.max_iterations + 1):
        G, b = _program(problem, dem, state, frame, n_dem, sigma, active)
        frac = (it - 1) / iteration.max_iterations
        stop = (lambda: bool(progress(frac))) if progress is not None else None
        # After the first program, one that cannot lower the objective by
        # tol_objective is not solved to the end (structured method only).
        target = f_cur * (1.0 - settings.tol_objective) if it > 1 else None
        try:
            lp = solve_l1(G, b, -bounds, bounds, settings.time_limit, settings.solver, stop,
                          points=PointColumns(nb, P, 3, k), target=target)
        except ConvergenceError as exc:
            # Infeasible, time limit, no convergence: stop here with the last
            # accepted state (the start if this was the first program).
            reason = (f"stopped: linear program {it} was not solved ({exc}); the last accepted "
                      f"state (after {it - 1} programs) is kept")
            warnings.append(f"L1 refinement {reason}.")
            break
        lp_seconds += lp.seconds
        solver_used = lp.solver
        bound_plane = float(bounds[nb]) if npnt else 0.0
        if lp.above_target:
            history.append(_history_row(it, f_cur, lp, False, bound_plane))
            converged = True
            reason = (f"converged: the linear program proved that no step lowers the objective "
                      f"by {settings.tol_objective:g} (relative)")
            break
        z = lp.z
        trial = state.copy()
        trial.bias[:, active] += z[:nb].reshape(I, k)
        dp = z[nb:nb + npnt].reshape(P, 3)
        apply_point_step(trial, dp[:, 0], dp[:, 1], dp[:, 2])
        trial.dem_bias[:n_dem] += z[nb + npnt:]
        f_new = _objective(problem, dem, trial, frame, n_dem, sigma)
        step_plane = float(np.max(dm.hypot(dp[:, 0], dp[:, 1])))
        step_h = float(np.max(np.abs(dp[:, 2])))
        step_b = float(np.max(np.abs(z[:nb]))) if nb else 0.0
        accepted = np.isfinite(f_new) and f_new <= f_cur * (1 + 1e-12)
        history.append(_history_row(it, f_new if accepted else f_cur, lp, accepted, bound_plane,
                                    step_plane, step_h, step_b))
        # Gain of the step: realised when accepted, predicted by the program
        # when not (then the program sees nothing to gain either).
        predicted = f_cur - lp.objective
        gain = (f_cur - f_new) if accepted else predicted
        flat = gain <= settings.tol_objective * max(f_cur, 1e-300)
        agreement = (f_cur - f_new) / predicted if predicted > 0 else 0.0
        # A step inside the trust region whose gain the linear model predicted
        # to within tol_objective: the program at the new point would only
        # repeat that model (on the large benchmark block the next program
        # found no gain and was rejected).
        exact = (accepted and np.all(np.abs(z) < 0.999 * bounds)
                 and abs(f_new - lp.objective) <= settings.tol_objective * max(f_new, 1e-300))
        if accepted:
            state, f_cur = trial, f_new
            # The region shrinks unless the linear program predicted the gain
            # well (then a region that limited the step is still right).
            if agreement < settings.keep_region:
                bounds = np.maximum(bounds * settings.shrink, floor)
        else:
            bounds = np.maximum(bounds * 0.25, floor)
        if progress is not None and progress(it / iteration.max_iterations):
            raise CancelledError("L1 refinement cancelled.")
        if accepted and step_plane < iteration.tol_plane and step_h < iteration.tol_height \
                and step_b < iteration.tol_bias:
            converged = True
            reason = (f"converged: steps below {iteration.tol_plane} m (plane), "
                      f"{iteration.tol_height} m (height), {iteration.tol_bias} px (bias)")
            break
        if exact:
            converged = True
            reason = (f"converged: the last step stayed inside the trust region and the linear "
                      f"model predicted its gain to {settings.tol_objective:g} of the objective")
            break
        if flat and it > 1:
            converged = True
            reason = (f"converged: the objective changed by less than "
                      f"{settings.tol_objective:g} (relative) in the last step")
            break
        if np.all(bounds <= floor * 1.0000001):
            converged = True
            reason = "converged: the trust region shrank to the thresholds"
            break
    timings = {"lp_s": lp_seconds, "solver": solver_used,
               "iterations_s": time.perf_counter() - t_start}
    timings["per_iteration_s"] = timings["iterations_s"] / max(len(history), 1)
    status = Status.CONVERGED if converged else (
        Status.STOPPED if reason.startswith("stopped") else Status.ITERATION_LIMIT)
    models = np.full(P, PointModel.DEM_WEIGHTED)
    free = iteration.datum and free_network(problem)
    if free and not settings.polish:
        warnings.append("No GCP: the L1 programs do not hold a free network's datum, so the "
                        "planar polish (with its inner constraints) follows on the measurements "
                        "L1 did not flag.")
    if not settings.polish and not free:
        ambiguous = None
        if settings.intersect:
            state, exclude, ambiguous = _intersect_points(problem, dem, state, frame, n_dem,
                                                          exclude, iteration)
        sol = (_ls_normals(problem, dem, state, frame, n_dem, active, exclude)
               if iteration.precision else None)
        result = finish("planar+L1", problem, dem, state, sol, history, status, reason,
                        warnings, timings, iteration.precision, models, problem.sigmas.dem,
                        exclude=exclude)
        return result if ambiguous is None else replace(result, ambiguous=ambiguous)
    # Polish: the planar adjustment again, on the measurements the L1 solution
    # did not flag and on the DEM corrected by the L1 estimate of its offset.
    # L1 concentrates misfit in few residuals, so exclusion asks for more
    # (L1_FLAG_K) than the final flags of the polished residuals (FLAG_K).
    flags = standardised(problem, linearise(problem, state, jacobians=False).r)[0] > L1_FLAG_K
    if exclude is not None:
        flags = flags | exclude
    corrected = CorrectedDem(dem, frame.lon0, frame.lat0, state.dem_bias[:n_dem]) if n_dem else dem
    # The polish iterates as a planar adjustment does (not by the programs'
    # limit), with the refinement's Huber threshold and precision.
    polish = IterationSettings(huber_k=iteration.huber_k, precision=iteration.precision)
    polished = planar_adjustment(problem, corrected, PlanarSettings(polish), state=state,
                                 exclude=flags)
    final = polished.state.copy()
    final.dem_bias = state.dem_bias.copy()
    if converged and polished.status != Status.CONVERGED:
        status = polished.status
    return replace(
        polished, method="planar+L1", state=final, status=status,
        reason=(f"L1 {reason} after {len(history)} linear programs; planar polish on "
                f"{int((~flags).sum())} unflagged measurements: {polished.reason}"),
        warnings=tuple(warnings) + tuple(polished.warnings), flagged=polished.flagged | flags,
        history=tuple(history) + tuple(dict(h, stage="polish") for h in polished.history),
        iterations=len(history) + polished.iterations,
        timings=dict(timings, polish_s=polished.timings.get("iterations_s", 0.0)))


def _intersect_points(problem, dem, state, frame, n_dem, exclude, iteration):
    """Least-squares coordinates of every point with the image parameters
    and the DEM correction of the L1 solution ``state`` held
    (:func:`kernel.intersect_points`): its image measurements (pixels) except
    those left out and those L1 flagged (standardised residual above
    L1_FLAG_K), its height h = DEM(lon, lat) + correction (metres above the
    ellipsoid, sigma_DEM) and, for a GCP, its survey. A tie point of two
    measurements, one of them flagged, loses both. Returns the new state,
    the measurements left out (M,) and the ambiguous ones among them (M,),
    boolean.
    """
    given = np.zeros(problem.n_obs, bool) if exclude is None else exclude
    flags = (standardised(problem, linearise(problem, state, jacobians=False).r)[0]
             > L1_FLAG_K) & ~given
    n_used = np.bincount(problem.obs_point[~given], minlength=problem.n_points)
    hit = np.bincount(problem.obs_point[flags], minlength=problem.n_points) > 0
    pair = (problem.role == Role.TIE) & (n_used == 2) & hit
    ambiguous = pair[problem.obs_point] & ~given
    out = given | flags | ambiguous
    corrected = CorrectedDem(dem, frame.lon0, frame.lat0, state.dem_bias[:n_dem]) if n_dem else dem
    state, _ = intersect_points(problem, corrected, state, out, np.ones(problem.n_points, bool),
                                problem.sigmas.dem, iteration.tol_plane, iteration.tol_height)
    return state, out, ambiguous


def _history_row(it, objective, lp, accepted, bound_plane, plane=0.0, dh=0.0, bias=0.0):
    """One linear program in the refinement's history: objectives, largest
    steps (metres, metres, pixels), trust region, solve time (s)."""
    return {"iteration": it, "objective": objective, "lp_objective": lp.objective,
            "accepted": bool(accepted), "max_point_step_m": plane, "max_dh_m": dh,
            "max_bias_step_px": bias, "bound_plane_m": bound_plane, "lp_seconds": lp.seconds}


def _program(problem, dem, state, frame, n_dem, sigma, active):
    """Weighted partials G and residuals b of the linearised L1 problem."""
    P, I = problem.n_points, problem.n_images
    k = len(active)
    nb, npnt = I * k, 3 * P
    nz = nb + npnt + n_dem
    lin = linearise(problem, state)
    M = problem.n_obs
    w = 1.0 / sigma
    rows, cols, vals, rhs = [], [], [], []
    # Image measurements: 2 rows each; bias columns then point columns.
    r_idx = np.arange(2 * M).reshape(M, 2)
    for axis in range(2):
        rr = r_idx[:, axis]
        for c, a in enumerate(active):
            v = lin.A[:, axis, a] * w
            nzm = v != 0
            rows.append(rr[nzm])
            cols.append(problem.obs_image[nzm] * k + c)
            vals.append(v[nzm])
        for d in range(3):
            rows.append(rr)
            cols.append(nb + problem.obs_point * 3 + d)
            vals.append(lin.B[:, axis, d] * w)
    rhs.append((lin.r * w[:, None]).ravel())
    row0 = 2 * M
    # DEM pseudo-observations: v = DEM + c - h ; G = (-gE, -gN, 1, -Phi).
    hd, gx, gy = dem.sample_with_gradient(state.lon, state.lat)
    mx, my = metres_per_degree(state.lat)
    Phi = _dem_terms(frame, state, n_dem)
    corr = _dem_correction(Phi, state, n_dem)
    ok = np.isfinite(hd)
    pts = np.nonzero(ok)[0]
    wd = 1.0 / problem.sigmas.dem
    rr = row0 + np.arange(pts.size)
    for d, v in ((0, -gx[pts] / mx[pts]), (1, -gy[pts] / my[pts]), (2, np.ones(pts.size))):
        v = np.where(np.isfinite(v), v, 0.0)
        rows.append(rr)
        cols.append(nb + pts * 3 + d)
        vals.append(v * wd)
    for c in range(n_dem):
        rows.append(rr)
        cols.append(np.full(pts.size, nb + npnt + c))
        vals.append(-Phi[pts, c] * wd)
    rhs.append(((hd + corr - state.h)[pts]) * wd)
    row0 += pts.size
    # GCP coordinates.
    ctl = np.nonzero(problem.role == Role.CONTROL)[0]
    if ctl.size:
        mxc, myc = metres_per_degree(state.lat[ctl])
        resid = np.stack([(problem.survey[ctl, 0] - state.lon[ctl]) * mxc,
                          (problem.survey[ctl, 1] - state.lat[ctl]) * myc,
                          problem.survey[ctl, 2] - state.h[ctl]], axis=1)
        plane, height = problem.control_sigmas()
        wg = np.stack([1 / plane[ctl], 1 / plane[ctl], 1 / height[ctl]], axis=1)
        rr = row0 + np.arange(3 * ctl.size)
        rows.append(rr)
        cols.append((nb + ctl[:, None] * 3 + np.arange(3)[None, :]).ravel())
        vals.append(wg.ravel())
        rhs.append((resid * wg).ravel())
        row0 += 3 * ctl.size
    # Bias priors.
    wb = 1.0 / problem.sigmas.bias_vector()[active]
    rr = row0 + np.arange(nb)
    rows.append(rr)
    cols.append(np.arange(nb))
    vals.append(np.tile(wb, I))
    rhs.append((-state.bias[:, active] * wb).ravel())
    row0 += nb
    G = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(row0, nz))
    return G, np.concatenate(rhs)


def _ls_normals(problem, dem, state, frame, n_dem, active, exclude=None):
    """Least-squares normal equations at ``state``: image measurements not
    flagged as blunders nor left out (``exclude``), each point's DEM height
    (with the block's DEM correction held fixed) and the GCP coordinates as
    weighted observations. Gives the precision of an unpolished L1 result."""
    lin = linearise(problem, state)
    z, _ = standardised(problem, lin.r)
    sigma = problem.obs_sigma()
    w = np.repeat((1.0 / sigma ** 2)[:, None], 2, axis=1)
    w[z > FLAG_K] = 0.0
    if exclude is not None:
        w[exclude] = 0.0
    P = problem.n_points
    hd, gx, gy = dem.sample_with_gradient(state.lon, state.lat)
    mx, my = metres_per_degree(state.lat)
    g = np.stack([-gx / mx, -gy / my, np.ones(P)], axis=1)
    g = np.where(np.isfinite(g), g, 0.0)
    r_dem = hd + _dem_correction(_dem_terms(frame, state, n_dem), state, n_dem) - state.h
    r_dem = np.where(np.isfinite(r_dem), r_dem, 0.0)
    wd = 1.0 / problem.sigmas.dem ** 2
    Npp, bpp = point_priors(problem, state, 3)
    Npp += wd * g[:, :, None] * g[:, None, :]
    bpp += wd * g * r_dem[:, None]
    Nee, bee = bias_priors(problem, state)
    return solve_step(lin.r, w, lin.A[:, :, active], lin.B, problem.obs_image, problem.obs_point,
                      problem.n_images, P, Nee, bee, Npp, bpp)
