"""Planar block adjustment (the seed paper's first estimator).

Unknowns: the bias parameters of every image and the planimetric coordinates
of every point (tie and check points; GCPs too, held by their surveyed
coordinates as weighted observations). The height of a tie or check point is
not estimated: it is re-read from the DEM after every iteration, and the DEM
slope enters the linearisation (moving a point moves its height). GCP heights
are their surveyed heights. The iteration stops when the point corrections,
the bias corrections and the height changes are all below their thresholds.

Least squares with an optional Huber re-weighting (robust against blunders);
sparse normal equations with the point blocks eliminated (see normal.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np

from . import detmath as dm
from .block import Problem, Role, State, apply_point_step, linearise
from .dem import Dem
from .errors import CancelledError, ConvergenceError, MeasurementError
from .normal import covariances, solve_step
from .raytrace import RayTraceSettings, metres_per_degree, trace_points


@dataclass(frozen=True)
class PlanarSettings:
    """Settings of the planar adjustment.

    Attributes
    ----------
    max_iterations : int
    tol_plane : float
        Largest point correction (metres) for convergence.
    tol_height : float
        Largest DEM height change (metres) for convergence.
    tol_bias : float
        Largest bias correction (pixels) for convergence.
    huber_k : float or None
        Residuals beyond this many sigmas get Huber weights (None: plain
        least squares).
    precision : bool
        Compute the covariances of parameters and points at the end.
    """

    max_iterations: int = 30
    tol_plane: float = 1e-3
    tol_height: float = 1e-3
    tol_bias: float = 1e-4
    huber_k: Optional[float] = 3.0
    precision: bool = True


@dataclass(eq=False)
class AdjustmentResult:
    """Outcome of an adjustment.

    Attributes
    ----------
    method : str
    state : State
        Final estimate (bias parameters normalised, see block.py).
    converged : bool
    iterations : int
    reason : str
        Why the iteration stopped, in words.
    history : list of dict
        Per iteration: rms_px, max_point_step_m, max_dh_m, max_bias_step_px,
        objective.
    residuals : ndarray, shape (M, 2)
        Pixels (observed minus adjusted).
    sigma0 : float
        A-posteriori standard deviation of unit weight.
    bias_sigma : ndarray, shape (I, 6) or None
        Standard deviations of the normalised bias parameters (pixels).
    point_sigma : ndarray, shape (P, 3) or None
        Standard deviations east, north, up (metres).
    flagged : ndarray of bool, shape (M,)
        Measurements flagged as blunders (standardised residual above 4).
    std_residual : ndarray, shape (M,)
        Largest standardised residual of each measurement.
    warnings : list of str
    timings : dict
    ambiguous : ndarray of bool, shape (M,) or None
        Flagged measurements of tie points that blunder removal left without
        redundancy and removed whole: which of them is wrong cannot be told.
    """

    method: str
    state: State
    converged: bool
    iterations: int
    reason: str
    history: List[dict]
    residuals: np.ndarray
    sigma0: float
    bias_sigma: Optional[np.ndarray]
    point_sigma: Optional[np.ndarray]
    flagged: np.ndarray
    std_residual: np.ndarray
    warnings: List[str] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    ambiguous: Optional[np.ndarray] = None

    def unresolved(self) -> np.ndarray:
        """``ambiguous``, all False when blunder removal did not run."""
        if self.ambiguous is None:
            return np.zeros(self.flagged.shape, dtype=bool)
        return self.ambiguous

    def named(self) -> np.ndarray:
        """Measurements named as possible blunders (flagged, not unresolved)."""
        return self.flagged & ~self.unresolved()


def initial_state(problem: Problem, dem: Dem, settings: RayTraceSettings = RayTraceSettings()):
    """Start values: bias zero, tie and check points ray-traced onto the DEM
    (mean over their images), GCPs at their surveyed coordinates.

    Raises
    ------
    MeasurementError
        When no ray of a tie or check point reaches the DEM (the message names
        the point).
    """
    est = trace_points(dict(zip(problem.image_ids, problem.rpcs)),
                       problem.point_ids[problem.obs_point],
                       np.array(problem.image_ids)[problem.obs_image],
                       problem.sample, problem.line, dem, settings)
    index = {p: k for k, p in enumerate(est.point_id.tolist())}
    order = np.array([index[p] for p in problem.point_ids.tolist()])
    lon, lat, h = est.lon[order].copy(), est.lat[order].copy(), est.h[order].copy()
    ctl = problem.role == Role.CONTROL
    lon[ctl], lat[ctl], h[ctl] = problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2]
    bad = np.nonzero(~ctl & ~(np.isfinite(lon) & np.isfinite(h)))[0]
    if bad.size:
        names = ", ".join(problem.point_ids[bad[:5]].tolist())
        raise MeasurementError(
            f"No ray of point(s) {names}{' ...' if bad.size > 5 else ''} reaches the DEM (outside "
            "it or on nodata): give a DEM that covers them or remove them.")
    return State(bias=np.zeros((problem.n_images, 6)), lon=lon, lat=lat, h=h), est


#: Curvature kept for residuals beyond the Huber threshold in a Newton step
#: (their exact curvature is 0; see ``robust_step``).
HUBER_CURVATURE_FLOOR = 0.01


#: Newton steps on the Huber loss start once fewer than this fraction of the
#: down-weighted residuals changed side of the threshold since the last
#: iteration. Chosen by measurement: every step at once diverged with 5 %
#: blunders of 20-100 px; an exact repeat waited 8 iterations on a clean
#: 96-image block, this rule 6 (re-weighting alone: 14), same solution.
NEWTON_SWITCH = 0.02


def newton_ready(out, last):
    """True when the Huber outlier masks ``out`` and ``last`` (M, 2) differ in
    fewer than NEWTON_SWITCH of the outliers."""
    if out is None or last is None:
        return False
    return np.count_nonzero(out != last) <= NEWTON_SWITCH * max(np.count_nonzero(out), 1)


def robust_step(problem, state, lin, A, B, sigma, huber_k, it, last_out, exclude=None,
                should_stop=None, min_inside=1):
    """Solve one step of the planar or bundle adjustment: weights, priors and
    the Schur-reduced normal equations (``solve_step``).

    Iteration ``it`` = 1 is plain least squares: residuals (pixels), weights
    1 / sigma^2. After it, residuals beyond ``huber_k`` sigmas are
    down-weighted by huber_k / |z| (iteratively re-weighted least squares),
    which converges linearly: on the simulator's 1,000-image block 13
    iterations, each step about half the last. Once the mask of those
    residuals settles (``newton_ready`` against ``last_out``), they instead
    keep their clipped gradient (huber_k / sigma) with almost no curvature,
    passed as a residual and a weight whose product is that gradient: a
    Newton step on the Huber loss, same fixed point (the same M-estimate), a
    few steps instead of many. Residuals of a point with fewer than
    ``min_inside`` measurements inside the threshold (enough to fix the
    point: 1 in planimetry, 2 in 3D) keep the re-weighting (a Newton step
    would have no curvature to stop it). ``exclude`` (M,) leaves
    measurements out; ``B`` has d = 2 or 3 point columns.

    Returns
    -------
    sol : SchurSolution
    out : ndarray of bool, shape (M, 2), or None
        The Huber mask of this iteration (None in the first).
    """
    w = np.repeat((1.0 / sigma ** 2)[:, None], 2, axis=1)
    r = lin.r
    out = None
    if huber_k is not None and it > 1:
        z = np.abs(r) / sigma[:, None]
        out = z > huber_k
        irls = huber_k / np.maximum(z, 1e-300)
        if not newton_ready(out, last_out):
            w = np.where(out, w * irls, w)
        else:
            inside = np.bincount(problem.obs_point, weights=(~out.any(axis=1)).astype(float),
                                 minlength=problem.n_points)
            steady = (inside >= min_inside)[problem.obs_point][:, None] & out
            eps = HUBER_CURVATURE_FLOOR
            r = np.where(steady, np.sign(r) * huber_k * sigma[:, None] / eps, r)
            w = np.where(steady, w * eps, np.where(out, w * irls, w))
    if exclude is not None:
        w[exclude] = 0.0
    Nee, bee = _bias_priors(problem, state, list(problem.bias_model.active))
    Npp, bpp = point_priors(problem, state, B.shape[2])
    sol = solve_step(r, w, A, B, problem.obs_image, problem.obs_point, problem.n_images,
                     problem.n_points, Nee, bee, Npp, bpp, should_stop)
    return sol, out


def _bias_priors(problem, state, active):
    k = len(active)
    wb = 1.0 / problem.sigmas.bias_vector()[active] ** 2
    Nee = np.zeros((problem.n_images, k, k))
    Nee[:, np.arange(k), np.arange(k)] = wb
    bee = -wb * state.bias[:, active]
    return Nee, bee


def point_priors(problem: Problem, state: State, dims: int):
    """Prior normal blocks and right-hand sides of the points, shapes (P, d, d)
    and (P, d), d = 2 (planimetry) or 3: the GCPs' surveyed coordinates as
    weighted observations, and a vanishing ridge that keeps a point whose
    measurements are all excluded solvable (it then stays where it is)."""
    P = problem.n_points
    Npp = np.tile(1e-9 * np.eye(dims)[None], (P, 1, 1))
    bpp = np.zeros((P, dims))
    ctl = np.nonzero(problem.role == Role.CONTROL)[0]
    if ctl.size:
        mx, my = metres_per_degree(state.lat[ctl])
        resid = [(problem.survey[ctl, 0] - state.lon[ctl]) * mx,
                 (problem.survey[ctl, 1] - state.lat[ctl]) * my,
                 problem.survey[ctl, 2] - state.h[ctl]]
        w = [1 / problem.sigmas.gcp_plane ** 2] * 2 + [1 / problem.sigmas.gcp_height ** 2]
        for d in range(dims):
            Npp[ctl, d, d] += w[d]
            bpp[ctl, d] += w[d] * resid[d]
    return Npp, bpp


def standardised(problem: Problem, r: np.ndarray):
    """Standardised residuals (|v| / sigma / s0) and s0, the robust sigma0
    (median absolute deviation of the normalised residuals), at least 1."""
    z = np.max(np.abs(r), axis=1) / problem.obs_sigma()
    # Never below 1: L1 solutions have many exact zeros, and a-priori sigmas
    # that are too pessimistic must not make flags more eager.
    s0 = max(1.4826 * float(np.median(np.abs(r) / problem.obs_sigma()[:, None])), 1.0)
    return z / s0, s0


def planar_adjustment(problem: Problem, dem: Dem, settings: PlanarSettings = PlanarSettings(),
                      state: Optional[State] = None,
                      progress: Optional[Callable[[float], bool]] = None,
                      exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """Planar block adjustment; see the module docstring.

    Parameters
    ----------
    problem : Problem
    dem : Dem
        Heights in metres above the WGS84 ellipsoid.
    state : State, optional
        Start values (default: :func:`initial_state`).
    progress : callable(fraction) -> bool, optional
        Returning True cancels (:class:`CancelledError`).
    exclude : ndarray of bool, shape (M,), optional
        Measurements left out (flagged blunders).
    """
    t0 = time.perf_counter()
    timings = {}
    warnings: List[str] = []
    if state is None:
        state, _ = initial_state(problem, dem)
    state = state.copy()
    timings["initial_values_s"] = time.perf_counter() - t0
    active = list(problem.bias_model.active)
    ctl = problem.role == Role.CONTROL
    free = ~ctl
    sigma = problem.obs_sigma()
    # Heights of free points come from the DEM from the start.
    h0 = dem.sample(state.lon[free], state.lat[free])
    state.h[free] = np.where(np.isfinite(h0), h0, state.h[free])
    history = []
    converged = False
    reason = "iteration limit reached"
    sol = None
    last_out = None
    t_it = time.perf_counter()
    for it in range(1, settings.max_iterations + 1):
        frac = (it - 1) / settings.max_iterations
        stop = (lambda: bool(progress(frac))) if progress is not None else None
        lin = linearise(problem, state)
        if stop is not None and stop():
            raise CancelledError("Planar adjustment cancelled.")
        _, gx, gy = dem.sample_with_gradient(state.lon, state.lat)
        mx, my = metres_per_degree(state.lat)
        ge = np.where(free, gx / mx, 0.0)   # metres of height per metre east
        gn = np.where(free, gy / my, 0.0)
        ge = np.where(np.isfinite(ge), ge, 0.0)
        gn = np.where(np.isfinite(gn), gn, 0.0)
        p = problem.obs_point
        B2 = lin.B[:, :, :2] + lin.B[:, :, 2:3] * np.stack([ge[p], gn[p]], axis=1)[:, None, :]
        sol, last_out = robust_step(problem, state, lin, lin.A[:, :, active], B2, sigma,
                                    settings.huber_k, it, last_out, exclude, stop)
        if not np.all(np.isfinite(sol.d_point)) or not np.all(np.isfinite(sol.d_bias)):
            raise ConvergenceError("The planar adjustment became singular (a point or image "
                                   "without enough observations); check the measurements.")
        state.bias[:, active] += sol.d_bias
        apply_point_step(state, sol.d_point[:, 0], sol.d_point[:, 1])
        h_new = dem.sample(state.lon[free], state.lat[free])
        off = ~np.isfinite(h_new)
        if off.any():
            names = problem.point_ids[free][off]
            warnings.append(f"Point(s) {', '.join(names[:5].tolist())} moved off the DEM; their "
                            "last height is kept.")
            h_new = np.where(off, state.h[free], h_new)
        dh = h_new - state.h[free]
        state.h[free] = h_new
        step = float(np.max(dm.hypot(sol.d_point[:, 0], sol.d_point[:, 1])))
        max_dh = float(np.max(np.abs(dh))) if dh.size else 0.0
        bias_step = float(np.max(np.abs(sol.d_bias))) if sol.d_bias.size else 0.0
        rms = float(np.sqrt(np.mean(lin.r ** 2)))
        history.append({"iteration": it, "rms_px": rms, "max_point_step_m": step,
                        "max_dh_m": max_dh, "max_bias_step_px": bias_step})
        if progress is not None and progress(it / settings.max_iterations):
            raise CancelledError("Planar adjustment cancelled.")
        if step < settings.tol_plane and max_dh < settings.tol_height and \
                bias_step < settings.tol_bias:
            converged = True
            reason = (f"converged: point corrections < {settings.tol_plane} m, height changes < "
                      f"{settings.tol_height} m, bias corrections < {settings.tol_bias} px")
            break
        if it > 5 and rms > 10 * history[0]["rms_px"]:
            reason = "diverging: the residuals grow; check the measurements and the DEM"
            break
    timings["iterations_s"] = time.perf_counter() - t_it
    timings["per_iteration_s"] = timings["iterations_s"] / max(len(history), 1)
    return _finish("planar", problem, dem, state, sol, history, converged, reason, warnings,
                   timings, settings.precision, dims=2)


def _finish(method, problem, dem, state, sol, history, converged, reason, warnings, timings,
            precision, dims):
    lin = linearise(problem, state, jacobians=False)
    r = lin.r
    z, s0_robust = standardised(problem, r)
    flagged = z > 4.0
    sigma = problem.obs_sigma()
    inl = ~flagged
    k = len(problem.bias_model.active)
    n_gcp = int((problem.role == Role.CONTROL).sum())
    n_eq = 2 * int(inl.sum()) + problem.n_images * k + dims * n_gcp
    n_unk = problem.n_images * k + dims * problem.n_points
    dof = max(n_eq - n_unk, 1)
    vtpv = float(np.sum((r[inl] / sigma[inl, None]) ** 2))
    sigma0 = float(np.sqrt(vtpv / dof))
    bias_sigma = point_sigma = None
    t0 = time.perf_counter()
    if precision and sol is not None:
        C_bias, C_point = covariances(sol, sigma0 ** 2)
        bs = np.full((problem.n_images, 6), np.nan)
        bs[:, list(problem.bias_model.active)] = np.sqrt(np.diag(C_bias)).reshape(problem.n_images, k)
        bias_sigma = bs
        point_sigma = np.full((problem.n_points, 3), np.nan)
        point_sigma[:, 0] = np.sqrt(C_point[:, 0, 0])
        point_sigma[:, 1] = np.sqrt(C_point[:, 1, 1])
        if dims == 3:
            point_sigma[:, 2] = np.sqrt(C_point[:, 2, 2])
        else:
            # Heights come from the DEM: its error plus the slope times the
            # planimetric uncertainty.
            _, gx, gy = dem.sample_with_gradient(state.lon, state.lat)
            mx, my = metres_per_degree(state.lat)
            g = np.stack([gx / mx, gy / my], axis=1)
            g = np.where(np.isfinite(g), g, 0.0)
            var = problem.sigmas.dem ** 2 + np.einsum("pi,pij,pj->p", g, C_point, g)
            ctl = problem.role == Role.CONTROL
            var[ctl] = problem.sigmas.gcp_height ** 2
            point_sigma[:, 2] = np.sqrt(var)
    timings["precision_s"] = time.perf_counter() - t0
    return AdjustmentResult(method=method, state=state, converged=converged,
                            iterations=len(history), reason=reason, history=history, residuals=r,
                            sigma0=sigma0, bias_sigma=bias_sigma, point_sigma=point_sigma,
                            flagged=flagged, std_residual=z, warnings=warnings, timings=timings)
