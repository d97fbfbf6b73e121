"""The least-squares kernel of every adjustment method.

One Gauss-Newton driver (:func:`iterate`) over the bias parameters of every
image and the corrections of every point. It does not know the method: a
method is a choice of parametrisation per point (:class:`PointModel`) and of
observations.

* ``ON_DEM``: two unknowns (east, north, metres); the height is read from the
  DEM after every step and the DEM slope enters the linearisation (the
  planar adjustment).
* ``FREE``: three unknowns (east, north, up) fixed by the rays alone (the
  bundle adjustment).
* ``DEM_WEIGHTED``: three unknowns, and the DEM height is one more
  observation ``h = DEM(lon, lat) + c`` with weight 1 / sigma_DEM^2 (the
  adaptive method). Under weak convergence the rays barely see the height
  and the DEM observation holds it; under strong convergence the rays
  outweigh it and it only damps the weakest points.

GCPs always have their surveyed coordinates as weighted observations (in the
planimetric parametrisation their height is the surveyed one). The image
measurements have weights 1 / sigma_px^2 (``Problem.obs_sigma``), the bias
parameters their priors (``Sigmas.bias_vector``).

Results are immutable (:class:`AdjustmentResult`, with a :class:`Status`
code); a later stage (L1 refinement, blunder removal, variance components)
returns a new result.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Optional, Tuple

import numpy as np

from . import detmath as dm
from .block import Problem, Role, Sigmas, State, apply_point_step, linearise
from .dem import CorrectedDem, Dem
from .errors import CancelledError, ConvergenceError, MeasurementError
from .geodesy import metres_per_degree
from .normal import (_accumulate, _block_diag, _outer_sum, _vec_sum, covariances, invert_small,
                     solve_step)
from .raytrace import RayTraceSettings, trace_points

#: Final blunder flags: standardised residual (robust sigma0) above this.
FLAG_K = 4.0
#: Measurements an L1 solution leaves out before least squares: L1
#: concentrates the misfit in few residuals, so it asks for more.
L1_FLAG_K = 8.0
#: Huber threshold of the robust iterations (sigmas).
HUBER_K = 3.0
#: Divergence: after DIVERGENCE_AFTER iterations the RMS residual exceeds
#: DIVERGENCE_FACTOR times that of the first iteration.
DIVERGENCE_FACTOR = 10.0
DIVERGENCE_AFTER = 5
#: Convergence of the objective: for OBJECTIVE_STALL iterations in a row
#: it falls by less than OBJECTIVE_TOL times its own standard deviation
#: under the model (sqrt(m / 2) for m standardised residual coordinates: a
#: change nobody could tell from noise). On a large real block single gross
#: blunders keep creeping (tens of cm per iteration) long after the fit
#: stopped improving; this ends the iteration there.
OBJECTIVE_TOL = 1e-3
OBJECTIVE_STALL = 2


def objective(r, sigma, used, huber_k, dem_v=None, sigma_dem=None):
    """The function the iteration minimises, at residuals ``r`` (M, 2)
    (pixels) with sigmas ``sigma`` (M,): the sum over the ``used``
    measurements of the Huber loss (``huber_k``; squares when None) of the
    standardised residuals, plus the squared standardised DEM residuals
    ``dem_v`` (metres) when given."""
    z = np.abs(r[used] / sigma[used, None])
    if huber_k is None:
        f = 0.5 * float(np.sum(z * z))
    else:
        f = float(np.sum(np.where(z <= huber_k, 0.5 * z * z, huber_k * z - 0.5 * huber_k ** 2)))
    if dem_v is not None:
        f += 0.5 * float(np.sum((dem_v / sigma_dem) ** 2))
    return f
#: Curvature kept for residuals beyond the Huber threshold in a Newton step
#: (their exact curvature is 0; see ``robust_step``).
HUBER_CURVATURE_FLOOR = 0.01
#: Newton steps on the Huber loss start once fewer than this fraction of the
#: down-weighted residuals changed side of the threshold since the last
#: iteration. Chosen by measurement: every step at once diverged with 5 %
#: blunders of 20-100 px; an exact repeat waited 8 iterations on a clean
#: 96-image block, this rule 6 (re-weighting alone: 14), same solution.
NEWTON_SWITCH = 0.02
#: MAD to standard deviation of a normal distribution.
MAD_TO_SIGMA = 1.4826


class PointModel(enum.IntEnum):
    """Parametrisation of a point (see the module docstring)."""

    FREE = 0
    ON_DEM = 1
    DEM_WEIGHTED = 2


class Status(enum.IntEnum):
    """Why an adjustment stopped."""

    CONVERGED = 0
    ITERATION_LIMIT = 1
    DIVERGED = 2
    STOPPED = 3        #: a stage could not go on (e.g. an unsolved linear program)


@dataclass(frozen=True)
class LsqSettings:
    """Settings of the iteration.

    Attributes
    ----------
    max_iterations : int
    tol_plane : float
        Largest planimetric point correction (metres) for convergence.
    tol_height : float
        Largest height change (metres): DEM re-reading or up correction.
    tol_bias : float
        Largest bias correction (pixels).
    huber_k : float or None
        Residuals beyond this many sigmas get Huber weights (None: plain
        least squares).
    precision : bool
        Compute the covariances of parameters and points at the end.
    datum : bool
        Hold a free network (no GCP) in the vendor's datum by inner
        constraints (:func:`datum_constraints`); False leaves it to the
        bias priors.
    """

    max_iterations: int = 30
    tol_plane: float = 1e-3
    tol_height: float = 1e-3
    tol_bias: float = 1e-4
    huber_k: Optional[float] = HUBER_K
    precision: bool = True
    datum: bool = True


@dataclass(frozen=True)
class DemCorrection:
    """Planar DEM correction c0 + c1 * east_km + c2 * north_km about
    (lon0, lat0) (metres, metres per km), estimated from the GCP heights.

    Attributes
    ----------
    estimate, sigma : ndarray, shape (3,)
        Least-squares estimate and its standard deviation (NaN: not
        estimated).
    applied : ndarray, shape (3,)
        What is applied: the estimate shrunk by its significance,
        ``c * c^2 / (c^2 + sigma^2)`` (zero where not estimated).
    n_gcp : int
    residual_rms : float
        RMS of the GCP height minus corrected DEM (metres).
    """

    lon0: float
    lat0: float
    estimate: np.ndarray
    sigma: np.ndarray
    applied: np.ndarray
    n_gcp: int
    residual_rms: float


@dataclass(frozen=True)
class DemCorrectionModel:
    """The block's DEM correction as unknowns of the adjustment:
    ``c0 + c1 * east_km + c2 * north_km`` about (lon0, lat0) (metres, metres
    per km), added to the DEM height of every DEM-weighted point and
    observed at every GCP (its surveyed height minus the DEM).

    Attributes
    ----------
    terms : tuple of int
        The estimated coefficients among (0, 1, 2).
    prior_sigma : ndarray, shape (3,)
        Sigma of the zero-mean prior of each coefficient.
    """

    lon0: float
    lat0: float
    terms: Tuple[int, ...]
    prior_sigma: np.ndarray

    def design(self, lon, lat) -> np.ndarray:
        """Partials of the correction by the estimated terms, shape (N, g)."""
        mx, my = metres_per_degree(self.lat0)
        e = (np.asarray(lon, float) - self.lon0) * mx / 1000.0
        n = (np.asarray(lat, float) - self.lat0) * my / 1000.0
        cols = (np.ones_like(e), e, n)
        return np.stack([cols[t] for t in self.terms], axis=1)

    def corrected(self, dem, coeffs):
        """``dem`` plus the correction with coefficients ``coeffs`` (3,)."""
        return CorrectedDem(dem, self.lon0, self.lat0, coeffs)


@dataclass(frozen=True)
class VarianceComponents:
    """Weighted squares and redundancies of the observation groups at a
    least-squares solution (Foerstner's variance component estimation).

    Attributes
    ----------
    omega_img, omega_dem, omega_lin, omega_srv : float
        Sum of squared normalised residuals of the image measurements used,
        of the DEM height observations, of the priors of the linear bias
        terms (E1, E2, F1, F2) and of the image measurements of surveyed
        points (GCPs and check points; a part of the first group, zero when
        not split off).
    r_img, r_dem, r_lin, r_srv : float
        Their redundancies (sums of redundancy numbers). Each point's
        covariance is taken as the inverse of its own normal block (the
        camera part of its uncertainty left out: small where every image
        has many points); the bias covariances are the diagonal of the
        inverse reduced camera system (``prior_traces``).
    n_img, n_dem, n_lin, n_srv : int
        Number of observations of each group.
    """

    omega_img: float
    r_img: float
    omega_dem: float
    r_dem: float
    n_img: int
    n_dem: int
    omega_lin: float = 0.0
    r_lin: float = 0.0
    n_lin: int = 0
    omega_srv: float = 0.0
    r_srv: float = 0.0
    n_srv: int = 0


@dataclass(frozen=True, eq=False)
class AdjustmentResult:
    """Outcome of an adjustment (immutable: later stages return new ones).

    Attributes
    ----------
    method : str
    state : State
        Final estimate (bias parameters normalised, see block.py).
    status : Status
    iterations : int
    reason : str
        Why the iteration stopped, in words.
    history : tuple of dict
        Per iteration: rms_px, max_point_step_m, max_dh_m, max_bias_step_px.
    residuals : ndarray, shape (M, 2)
        Pixels (observed minus adjusted).
    sigma0 : float
        A-posteriori standard deviation of unit weight.
    bias_sigma : ndarray, shape (I, 6) or None
        Standard deviations of the normalised bias parameters (pixels).
    point_sigma : ndarray, shape (P, 3) or None
        Standard deviations east, north, up (metres).
    flagged : ndarray of bool, shape (M,)
        Measurements flagged as blunders (standardised residual above
        FLAG_K) or left out.
    std_residual : ndarray, shape (M,)
        Largest standardised residual of each measurement.
    warnings : tuple of str
    timings : dict
    ambiguous : ndarray of bool, shape (M,) or None
        Flagged measurements of tie points that blunder removal left without
        redundancy and removed whole: which of them is wrong cannot be told.
    dem_share : ndarray, shape (P,) or None
        Share of each point's height that comes from the DEM: 1 for heights
        read from the DEM, 0 for heights from the rays or the survey, the
        influence of the DEM observation (1 minus its redundancy number)
        for DEM-weighted points.
    sigma_px : float or None
        Estimated sigma of the tie-point image measurements (pixels), when
        variance components were estimated.
    sigma_dem : float or None
        Estimated sigma of the DEM heights (metres), likewise.
    dem_correction : DemCorrection or None
    components : VarianceComponents or None
        At the solution, for the DEM-weighted parametrisation.
    sigmas : Sigmas or None
        The a-priori sigmas in force at the end, when they were estimated.
    """

    method: str
    state: State
    status: Status
    iterations: int
    reason: str
    history: Tuple[dict, ...]
    residuals: np.ndarray
    sigma0: float
    bias_sigma: Optional[np.ndarray]
    point_sigma: Optional[np.ndarray]
    flagged: np.ndarray
    std_residual: np.ndarray
    warnings: Tuple[str, ...] = ()
    timings: dict = field(default_factory=dict)
    ambiguous: Optional[np.ndarray] = None
    dem_share: Optional[np.ndarray] = None
    sigma_px: Optional[float] = None
    sigma_dem: Optional[float] = None
    dem_correction: Optional[DemCorrection] = None
    components: Optional[VarianceComponents] = None
    sigmas: Optional[Sigmas] = None

    @property
    def converged(self) -> bool:
        return self.status == Status.CONVERGED

    def unresolved(self) -> np.ndarray:
        """``ambiguous``, all False when blunder removal did not run."""
        if self.ambiguous is None:
            return np.zeros(self.flagged.shape, dtype=bool)
        return self.ambiguous

    def named(self) -> np.ndarray:
        """Measurements named as possible blunders (flagged, not unresolved)."""
        return self.flagged & ~self.unresolved()

    def with_warnings(self, first=(), last=()) -> "AdjustmentResult":
        """The same result with warnings put before and after its own."""
        return replace(self, warnings=tuple(first) + tuple(self.warnings) + tuple(last))


def height_source(problem: Problem, result: AdjustmentResult) -> np.ndarray:
    """Where each point's height came from, shape (P,) of str: "survey"
    (GCPs), "dem" (at least half of it from the DEM) or "rays"."""
    share = result.dem_share if result.dem_share is not None else np.ones(problem.n_points)
    out = np.where(share >= 0.5, "dem", "rays").astype(object)
    out[problem.role == Role.CONTROL] = "survey"
    return out


def initial_state(problem: Problem, dem: Dem, settings: RayTraceSettings = RayTraceSettings(),
                  progress=None):
    """Start values: bias zero, tie and check points ray-traced onto the DEM
    (mean over their images), GCPs at their surveyed coordinates.
    ``progress`` (fraction done -> True to cancel) is polled once per image.

    A point none of whose rays reaches the DEM (outside its cover, on
    nodata) starts where its rays meet the DEM's fallback height (its
    median); the returned estimate's ``notes`` say how many.

    Raises
    ------
    MeasurementError
        When not even that places a point (its rays cannot be inverted).
    """
    models = dict(zip(problem.image_ids, problem.rpcs))
    est = trace_points(models, problem.point_ids[problem.obs_point],
                       np.array(problem.image_ids)[problem.obs_image],
                       problem.sample, problem.line, dem, settings, progress)
    index = {p: k for k, p in enumerate(est.point_id.tolist())}
    order = np.array([index[p] for p in problem.point_ids.tolist()])
    lon, lat, h = est.lon[order].copy(), est.lat[order].copy(), est.h[order].copy()
    ctl = problem.role == Role.CONTROL
    lon[ctl], lat[ctl], h[ctl] = problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2]
    bad = np.nonzero(~ctl & ~(np.isfinite(lon) & np.isfinite(lat) & np.isfinite(h)))[0]
    notes = ()
    if bad.size:
        h0 = float(getattr(dem, "fallback_height", np.nan))
        # Every ray of those points localized at that height, one call per
        # image, then averaged per point.
        rows = np.nonzero(np.isin(problem.obs_point, bad))[0]
        glon, glat, gh = (np.full(rows.size, np.nan) for _ in range(3))
        for j, rpc in enumerate(problem.rpcs):
            sel = np.nonzero(problem.obs_image[rows] == j)[0]
            if not sel.size:
                continue
            hk = h0 if np.isfinite(h0) else rpc.height_off
            loc = rpc.localize(problem.sample[rows[sel]], problem.line[rows[sel]],
                               np.full(sel.size, hk))
            ok = loc.converged
            glon[sel[ok]], glat[sel[ok]], gh[sel[ok]] = loc.lon[ok], loc.lat[ok], hk
        placed = np.isfinite(glon)
        pts = problem.obs_point[rows[placed]]
        n = np.bincount(pts, minlength=problem.n_points)
        has = n > 0
        for arr, vals in ((lon, glon), (lat, glat), (h, gh)):
            arr[has] = (np.bincount(pts, weights=vals[placed], minlength=problem.n_points)
                        [has] / n[has])
        still = bad[~(np.isfinite(lon[bad]) & np.isfinite(lat[bad]) & np.isfinite(h[bad]))]
        if still.size:
            names = ", ".join(problem.point_ids[still[:5]].tolist())
            raise MeasurementError(
                f"Point(s) {names}{' ...' if still.size > 5 else ''} cannot be placed: their "
                "rays reach neither the DEM nor its median height (RPC inversion failed).")
        ids = problem.point_ids[bad]
        notes = (f"{bad.size} of {problem.n_points} points have no DEM height under their rays "
                 f"(outside the DEM's cover or on nodata; e.g. {', '.join(ids[:5].tolist())}): "
                 f"they start at the DEM's median height ({h0:.1f} m), and their heights come "
                 "from their rays with a weak pull to it (sigma "
                 f"{getattr(dem, 'fallback_sigma', float('nan')):.0f} m) in the 3D methods; the "
                 "planar methods keep them at that height.",)
    est = replace(est, notes=notes)
    return State(bias=np.zeros((problem.n_images, 6)), lon=lon, lat=lat, h=h), est


def newton_ready(out, last):
    """True when the Huber outlier masks ``out`` and ``last`` (M, 2) differ in
    fewer than NEWTON_SWITCH of the outliers."""
    if out is None or last is None:
        return False
    return np.count_nonzero(out != last) <= NEWTON_SWITCH * max(np.count_nonzero(out), 1)


def robust_step(problem, state, lin, A, B, sigma, huber_k, it, last_out, exclude=None,
                should_stop=None, min_inside=1, Npp_extra=None, bpp_extra=None, globals_=None):
    """Solve one step: weights, priors and the Schur-reduced normal equations
    (``solve_step``).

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
    measurements out; ``B`` has d = 2 or 3 point columns; ``Npp_extra``
    (P, d, d) and ``bpp_extra`` (P, d) are further point observations (the
    DEM heights); ``globals_`` global unknowns (see ``solve_step``).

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
    Nee, bee = bias_priors(problem, state)
    Npp, bpp = point_priors(problem, state, B.shape[2])
    if Npp_extra is not None:
        Npp = Npp + Npp_extra
        bpp = bpp + bpp_extra
    sol = solve_step(r, w, A, B, problem.obs_image, problem.obs_point, problem.n_images,
                     problem.n_points, Nee, bee, Npp, bpp, should_stop, globals_)
    return sol, out


def bias_priors(problem: Problem, state: State):
    """Prior normal blocks (I, k, k) and right-hand sides (I, k) of the active
    bias parameters: zero with the sigmas of ``Sigmas.bias_vector``."""
    active = list(problem.bias_model.active)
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
    s0 = max(MAD_TO_SIGMA * float(np.median(np.abs(r) / problem.obs_sigma()[:, None])), 1.0)
    return z / s0, s0


def _dem_slopes(dem, state):
    """DEM height (m), and slopes east and north (metres per metre) at the
    points; slopes 0 where the DEM has none."""
    hd, gx, gy = dem.sample_with_gradient(state.lon, state.lat)
    mx, my = metres_per_degree(state.lat)
    ge, gn = gx / mx, gy / my
    return hd, np.where(np.isfinite(ge), ge, 0.0), np.where(np.isfinite(gn), gn, 0.0)


def dem_observations(problem, dem, state, weighted, sigma_dem, factor=None):
    """Normal blocks (P, 3, 3), right-hand sides (P, 3) and residuals (P,) of
    the DEM height observations ``h = DEM(lon, lat)`` of the points in
    ``weighted`` (metres; zero elsewhere and where the DEM has no value).

    The DEM is read at the point's current position and observes its height
    only: its slope does not enter the linearisation, so the iteration
    converges to the least-squares solution with the heights observed at
    the adjusted positions. Letting the slope of a coarse DEM steer the
    planimetry moves points along the errors of that slope, in steep
    terrain at the cost of check-point planimetry (not of heights; figures
    in the README); on nadir-only blocks it makes no difference (the rays
    fix planimetry there).

    ``factor`` (P,), optional, multiplies each point's weight
    (:func:`dem_declustering`).

    Returns N, b, v (DEM minus h), g (dv / d(east, north, up)) and the mask
    of points with a DEM value.
    """
    hd = dem.sample(state.lon, state.lat)
    ok = weighted & np.isfinite(hd)
    # Outside the DEM's cover a point keeps a weak pull towards the DEM's
    # fallback height: the rays alone may not fix its height.
    off = weighted & ~ok
    hd = np.where(off, getattr(dem, "fallback_height", np.nan), hd)
    v = np.where(ok | off, hd - state.h, 0.0)
    g = np.zeros((problem.n_points, 3))
    g[:, 2] = -1.0
    w = np.where(ok, 1.0 / sigma_dem ** 2, 0.0)
    if off.any():
        w = np.where(off, 1.0 / max(getattr(dem, "fallback_sigma", np.inf), sigma_dem) ** 2, w)
        v = np.where(np.isfinite(v), v, 0.0)
    if factor is not None:
        w = w * factor
    N = w[:, None, None] * g[:, :, None] * g[:, None, :]
    b = -(w * v)[:, None] * g
    return N, b, v, g, ok


def dem_declustering(state: State, points: np.ndarray, radius: float) -> np.ndarray:
    """Weight factors (P,) of the DEM height observations of ``points``
    (boolean (P,)): 1 / n, with n the number of those points within
    ``radius`` metres of the point (itself included); 1 elsewhere.

    A DEM's error is correlated over hundreds of metres to kilometres, so
    the DEM heights of points close together are not independent
    observations: with these factors the points within one radius weigh,
    together, like one DEM height in the block's parameters.
    """
    from scipy.spatial import cKDTree
    out = np.ones(state.lon.size)
    sel = np.nonzero(points)[0]
    if sel.size < 2 or radius <= 0:
        return out
    mx, my = metres_per_degree(float(np.mean(state.lat[sel])))
    xy = np.stack([state.lon[sel] * mx, state.lat[sel] * my], axis=1)
    n = cKDTree(xy).query_ball_point(xy, radius, return_length=True)
    out[sel] = 1.0 / np.asarray(n, float)
    return out


def intersect_points(problem: Problem, dem: Dem, state: State, out: np.ndarray,
                     weighted: np.ndarray, sigma_dem: float, tol_plane: float = 1e-3,
                     tol_height: float = 1e-3, max_iterations: int = 10):
    """Least-squares coordinates of every point with the image parameters of
    ``state`` held: a new state, and the inverses (P, 3, 3) of the points'
    normal matrices at it (east, north, up; square metres per unit weight).

    Each point is solved on its own (Gauss-Newton, 3 x 3 normals): its image
    measurements not in ``out`` (M,) (weights 1 / sigma^2, pixels), its
    height h = DEM(lon, lat) (metres above the ellipsoid, sigma ``sigma_dem``)
    where ``weighted`` (P,) and the DEM has a value, and a GCP's survey. The
    DEM is read at the point's current position (:func:`dem_observations`).
    """
    w = np.repeat(np.where(out, 0.0, 1.0 / problem.obs_sigma() ** 2)[:, None], 2, axis=1)
    state = state.copy()
    for _ in range(max_iterations):
        lin = linearise(problem, state)
        Npp, bpp = point_priors(problem, state, 3)
        Nd, bd, _, _, _ = dem_observations(problem, dem, state, weighted, sigma_dem)
        Npp = Npp + Nd + _accumulate(problem.obs_point, _outer_sum(lin.B, w, lin.B),
                                     problem.n_points)
        bpp = bpp + bd + _accumulate(problem.obs_point, _vec_sum(lin.B, w, lin.r),
                                     problem.n_points)
        Q = invert_small(Npp)
        dp = np.einsum("pij,pj->pi", Q, bpp)
        apply_point_step(state, dp[:, 0], dp[:, 1], dp[:, 2])
        if np.max(dm.hypot(dp[:, 0], dp[:, 1]), initial=0.0) < tol_plane \
                and np.max(np.abs(dp[:, 2]), initial=0.0) < tol_height:
            break
    return state, Q


def iterate(problem: Problem, dem: Dem, models: np.ndarray, settings: LsqSettings,
            state: State, method: str, progress: Optional[Callable[[float], bool]] = None,
            exclude: Optional[np.ndarray] = None, warnings=(),
            reweigh: Optional[Callable] = None,
            dem_correction: Optional[DemCorrectionModel] = None,
            datum: Optional[np.ndarray] = None,
            dem_factor: Optional[np.ndarray] = None) -> AdjustmentResult:
    """Gauss-Newton iterations to convergence for the point parametrisation
    ``models`` (PointModel per point, shape (P,)).

    ``datum`` (P, 3: lon, lat in degrees, h in metres above the ellipsoid)
    fixes the datum of a free network: the adjusted points keep the
    centroid, orientation and scale of these reference points (inner
    constraints, :func:`datum_constraints`); see :func:`vendor_reference`.

    Parameters
    ----------
    problem : Problem
    dem : Dem
        Heights in metres above the WGS84 ellipsoid (a corrected DEM for the
        DEM-weighted points when the block's DEM correction is applied).
    state : State
        Start values (not changed).
    method : str
        Name written into the result.
    progress : callable(fraction) -> bool, optional
        Returning True cancels (:class:`CancelledError`).
    exclude : ndarray of bool, shape (M,), optional
        Measurements left out (flagged blunders).
    reweigh : callable(problem, components) -> (problem, settled), optional
        Called from the second iteration on with the
        :class:`VarianceComponents` of the last step at the current state;
        returns the problem with new a-priori sigmas (image measurements,
        DEM) and whether they have settled. The iteration converges only
        once they have; the result then carries the final sigmas
        (``sigma_px``, ``sigma_dem``). Sigmas of the DEM heights are
        ``problem.sigmas.dem`` (metres).
    dem_correction : DemCorrectionModel, optional
        Estimate the block's DEM correction with the adjustment (3D
        parametrisations only); its coefficients are ``state.dem_bias``
        (start: the given state's) and the result's ``dem_correction``.
    dem_factor : ndarray, shape (P,), optional
        Factors of the DEM heights' weights in the iterations
        (:func:`dem_declustering`); at the end every point is intersected
        again with the image parameters held and its DEM height at full
        weight (:func:`intersect_points`): the factors limit what the DEM
        heights of many close points tell about the images, not what each
        tells about its own point.

    Raises
    ------
    ConvergenceError
        When the normal equations become singular.
    CancelledError
    """
    t0 = time.perf_counter()
    state = state.copy()
    models = np.asarray(models)
    ctl = problem.role == Role.CONTROL
    on_dem = (models == PointModel.ON_DEM) & ~ctl
    weighted = (models == PointModel.DEM_WEIGHTED) & ~ctl
    dims = 2 if np.all(on_dem | ctl) else 3
    active = list(problem.bias_model.active)
    sigma = problem.obs_sigma()
    warn = list(warnings)
    h0 = dem.sample(state.lon[on_dem], state.lat[on_dem])
    state.h[on_dem] = np.where(np.isfinite(h0), h0, state.h[on_dem])
    history = []
    status, reason = Status.ITERATION_LIMIT, \
        f"iteration limit of {settings.max_iterations} reached"
    sol = None
    last_out = None
    p = problem.obs_point
    min_inside = 1 if dims == 2 else 2
    settled = reweigh is None
    corr = dem_correction if dims == 3 and weighted.any() else None
    used = np.ones(problem.n_obs, bool) if exclude is None else ~exclude
    stalled = 0
    if datum is not None and corr is not None:
        raise ValueError("A DEM correction needs GCPs; a datum is for free networks.")
    for it in range(1, settings.max_iterations + 1):
        frac = (it - 1) / settings.max_iterations
        stop = (lambda: bool(progress(frac))) if progress is not None else None
        lin = linearise(problem, state)
        if stop is not None and stop():
            raise CancelledError(f"{method.capitalize()} adjustment cancelled.")
        if on_dem.any():
            _, ge, gn = _dem_slopes(dem, state)
            ge, gn = np.where(on_dem, ge, 0.0), np.where(on_dem, gn, 0.0)
            slope = np.stack([ge[p], gn[p]], axis=1)[:, None, :]
        else:
            slope = np.zeros((problem.n_obs, 1, 2))
        if dims == 2:
            B = lin.B[:, :, :2] + lin.B[:, :, 2:3] * slope
        else:
            # A point on the DEM keeps its third unknown at zero (unit ridge,
            # no measurement sees it): its height follows the DEM instead.
            B = lin.B.copy()
            B[:, :, :2] += lin.B[:, :, 2:3] * slope
            B[:, :, 2] = np.where(on_dem[p][:, None], 0.0, B[:, :, 2])
        obs_dem = dem if corr is None else corr.corrected(dem, state.dem_bias)
        if reweigh is not None and sol is not None:
            comp = _components(problem, obs_dem, state, sol, lin.r, used, on_dem, weighted,
                               problem.sigmas.dem, B, _correction_terms(
                                   problem, dem, state, corr, weighted, sol), lin.A)
            problem, settled = reweigh(problem, comp)
            sigma = problem.obs_sigma()
        sigma_dem = problem.sigmas.dem
        Nx = bx = glob = None
        dem_v = None
        if dims == 3:
            Nx, bx, v, _, ok = dem_observations(problem, obs_dem, state, weighted, sigma_dem,
                                                dem_factor)
            dem_v = v[ok]
            Nx[on_dem, 2, 2] += 1.0
            if corr is not None:
                glob = _correction_normals(problem, dem, state, corr, v, ok, sigma_dem)
        if datum is not None:
            # Points seen by one accepted ray are soft along it: the
            # conditions would move them instead of the block.
            views = np.bincount(p[used], minlength=problem.n_points)
            glob = datum_constraints(state, datum, dims, on_dem | ctl, views < 2)
        sol, last_out = robust_step(problem, state, lin, lin.A[:, :, active], B, sigma,
                                    settings.huber_k, it, last_out, exclude, stop, min_inside,
                                    Nx, bx, glob)
        if not (np.all(np.isfinite(sol.d_point)) and np.all(np.isfinite(sol.d_bias))):
            raise ConvergenceError(
                f"The {method} adjustment became singular (a point or an image without enough "
                "observations to fix it); check the measurements.")
        state.bias[:, active] += sol.d_bias
        if corr is not None:
            state.dem_bias[list(corr.terms)] += sol.d_global
        d_up = sol.d_point[:, 2] if dims == 3 else None
        apply_point_step(state, sol.d_point[:, 0], sol.d_point[:, 1], d_up)
        dh = np.zeros(problem.n_points)
        if dims == 3:
            dh = np.where(on_dem, 0.0, sol.d_point[:, 2])
        h_new = dem.sample(state.lon[on_dem], state.lat[on_dem])
        off = ~np.isfinite(h_new)
        if off.any():
            names = problem.point_ids[on_dem][off]
            msg = (f"Point(s) {', '.join(names[:5].tolist())} moved off the DEM; their last "
                   "height is kept.")
            if msg not in warn:
                warn.append(msg)
            h_new = np.where(off, state.h[on_dem], h_new)
        dh[on_dem] = h_new - state.h[on_dem]
        state.h[on_dem] = h_new
        step = float(np.max(dm.hypot(sol.d_point[:, 0], sol.d_point[:, 1])))
        max_dh = float(np.max(np.abs(dh))) if dh.size else 0.0
        if corr is not None and sol.d_global.size:
            max_dh = max(max_dh, float(np.max(np.abs(sol.d_global))))
        bias_step = float(np.max(np.abs(sol.d_bias))) if sol.d_bias.size else 0.0
        rms = float(np.sqrt(np.mean(lin.r ** 2)))
        # The loss the step was computed for: Huber from the second
        # iteration on, as in robust_step.
        f = objective(lin.r, sigma, used, settings.huber_k if it > 1 else None, dem_v,
                      sigma_dem)
        history.append({"iteration": it, "rms_px": rms, "max_point_step_m": step,
                        "max_dh_m": max_dh, "max_bias_step_px": bias_step, "objective": f})
        if len(history) >= 3 and \
                history[-2]["objective"] - f < OBJECTIVE_TOL * np.sqrt(used.sum()):
            stalled += 1
        else:
            stalled = 0
        if progress is not None and progress(it / settings.max_iterations):
            raise CancelledError(f"{method.capitalize()} adjustment cancelled.")
        if step < settings.tol_plane and max_dh < settings.tol_height and \
                bias_step < settings.tol_bias and settled:
            status = Status.CONVERGED
            reason = (f"converged: point corrections below {settings.tol_plane:g} m, height "
                      f"changes below {settings.tol_height:g} m, bias corrections below "
                      f"{settings.tol_bias:g} px")
            break
        if stalled >= OBJECTIVE_STALL and settled and step < 1e3 * settings.tol_plane:
            status = Status.CONVERGED
            reason = (f"converged: the objective fell by less than {OBJECTIVE_TOL:g} of its "
                      f"standard deviation in {OBJECTIVE_STALL} iterations; the largest point "
                      f"correction was still {step:.3g} m (single points creeping, e.g. "
                      "blunders)")
            break
        if it > DIVERGENCE_AFTER and rms > DIVERGENCE_FACTOR * history[0]["rms_px"]:
            status = Status.DIVERGED
            reason = "diverging: the residuals grow; check the measurements and the DEM"
            break
    obs_dem = dem if corr is None else corr.corrected(dem, state.dem_bias)
    Q = None
    if dem_factor is not None and dims == 3:
        state, Q = intersect_points(problem, obs_dem, state, ~used, weighted, problem.sigmas.dem,
                                    settings.tol_plane, settings.tol_height)
    t_it = time.perf_counter() - t0
    timings = {"iterations_s": t_it, "per_iteration_s": t_it / max(len(history), 1)}
    result = finish(method, problem, obs_dem, state, sol, history, status, reason, warn, timings,
                    settings.precision, models, problem.sigmas.dem, exclude)
    if Q is not None:
        # The share of the DEM in each intersected point's height, from its
        # own normals (the image parameters held).
        ok = weighted & np.isfinite(obs_dem.sample(state.lon, state.lat))
        share = np.clip(Q[:, 2, 2] / problem.sigmas.dem ** 2, 0.0, 1.0)
        result = replace(result, dem_share=np.where(ok, share, result.dem_share))
    if corr is not None and sol is not None:
        result = replace(result, dem_correction=_correction_result(
            problem, dem, state, corr, sol, result.sigma0))
    if reweigh is not None:
        result = replace(result, sigma_px=float(problem.sigmas.image_tp),
                         sigma_dem=float(problem.sigmas.dem), sigmas=problem.sigmas)
    return result


def datum_constraints(state: State, reference: np.ndarray, dims: int, fixed: np.ndarray,
                      left_out: Optional[np.ndarray] = None):
    """Inner constraints of a free network as bordered unknowns for
    ``solve_step`` (Lagrange multipliers): the corrections of the points
    (east, north, up, metres) from ``reference`` (P, 3: lon, lat in
    degrees, h in metres) have no component along an affine deformation of
    the block (a shift, and a linear function of the reference's east,
    north and height about its centroid), so that tie points, whatever
    their number, move the images only relative to one another, never the
    block. A similarity would not do: the affine bias of every image moved
    alike deforms the block affinely, and tie points see that only through
    the RPCs' small non-linearity.

    In 3D twelve conditions (each coordinate's correction orthogonal to 1,
    east, north, height); in 2D (heights on the DEM) six. Points in
    ``fixed`` (P,) (GCPs, heights held on the DEM in 3D) enter only through
    the coordinates they adjust; points in ``left_out`` (P,) not at all.

    Returns (Npg, Ngg, bg): Npg (P, dims, c) the condition coefficients, Ngg
    (c, c) zero, bg (c,) minus the conditions' current values, so that the
    step restores them.
    """
    lon0, lat0, h0 = reference[:, 0], reference[:, 1], reference[:, 2]
    mx, my = metres_per_degree(lat0)
    x = (lon0 - lon0.mean()) * mx
    y = (lat0 - lat0.mean()) * my
    z = h0 - h0.mean()
    radius = max(float(np.sqrt(np.mean(x * x + y * y))), 1.0)
    basis = [np.ones_like(x), x / radius, y / radius]
    if dims == 3 and np.ptp(z) > 1e-3 * radius:
        # Heights spread enough to tell a height-dependent deformation.
        basis.append(z / max(float(np.std(z)), 1e-9))
    c = dims * len(basis)
    Npg = np.zeros((x.size, dims, c))
    for axis in range(dims):
        for k, f in enumerate(basis):
            Npg[:, axis, axis * len(basis) + k] = f
    if dims == 3:
        Npg[fixed, 2, :] = 0.0
    if left_out is not None:
        Npg[left_out] = 0.0
    Npg /= np.sqrt(x.size)
    u = np.stack([(state.lon - lon0) * mx, (state.lat - lat0) * my, state.h - h0],
                 axis=1)[:, :dims]
    bg = -np.einsum("pdc,pd->c", Npg, u)
    return Npg, np.zeros((c, c)), bg


def vendor_solution(problem: Problem, dem: Dem, models: np.ndarray, state: State,
                    settings: "LsqSettings") -> AdjustmentResult:
    """The points where the vendor's RPCs put them: the same point
    parametrisation with the biases held at zero (priors of 1e-4 px), from
    ``state``; its residuals are those of the unadjusted block."""
    held = replace(problem, sigmas=replace(problem.sigmas, bias=1e-4, bias_linear=1e-4))
    ls = LsqSettings(max_iterations=min(settings.max_iterations, 10),
                     tol_plane=max(settings.tol_plane, 1e-2),
                     tol_height=max(settings.tol_height, 1e-2), tol_bias=1.0,
                     huber_k=settings.huber_k, precision=False)
    return iterate(held, dem, models, ls, state, "vendor")


def vendor_reference(problem: Problem, dem: Dem, models: np.ndarray, state: State,
                     settings: "LsqSettings") -> Optional[np.ndarray]:
    """The datum of a free network (:func:`datum_constraints`): the points
    of :func:`vendor_solution`, (P, 3) lon, lat (degrees), h (metres above
    the ellipsoid); None when the block has GCPs or ``settings.datum`` is
    off."""
    if not settings.datum or not free_network(problem):
        return None
    r = vendor_solution(problem, dem, models, state, settings)
    return np.stack([r.state.lon, r.state.lat, r.state.h], axis=1)


def free_network(problem: Problem) -> bool:
    """True when the block has no GCP (its datum is the vendor's)."""
    return not np.any(problem.role == Role.CONTROL)


#: Warning of every free-network adjustment.
FREE_NETWORK_NOTE = ("No GCP: a free network. The block keeps the vendor RPCs' absolute "
                     "position (the adjusted points keep the position, orientation, scale and "
                     "shape of their intersection with the vendor's RPCs); only the images' "
                     "relative biases are adjusted.")


def gcp_dem_heights(problem: Problem, dem: Dem):
    """lon, lat (degrees), surveyed height and DEM height (metres above the
    ellipsoid) of the GCPs where the DEM has a value, shape (n,) each."""
    ctl = np.nonzero(problem.role == Role.CONTROL)[0]
    hd = dem.sample(problem.survey[ctl, 0], problem.survey[ctl, 1])
    ok = np.isfinite(hd)
    ctl = ctl[ok]
    return problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2], hd[ok]


def _gcp_dem(problem, dem, corr):
    """Design (n, g) and DEM height (n,) at the GCPs with a DEM value, and
    their surveyed heights (n,) (metres)."""
    lon, lat, hs, hd = gcp_dem_heights(problem, dem)
    return corr.design(lon, lat), hd, hs


def _correction_normals(problem, dem, state, corr, v, ok, sigma_dem):
    """Normal equations of the DEM correction for ``solve_step``'s
    ``globals_``: the DEM observations of the points (residuals ``v`` with
    the current correction, DEM minus h), the GCPs' surveyed heights against
    the DEM, and the zero-mean prior of every coefficient."""
    terms = list(corr.terms)
    w = np.where(ok, 1.0 / sigma_dem ** 2, 0.0)
    phi = corr.design(state.lon, state.lat)
    Npg = np.zeros((problem.n_points, 3, len(terms)))
    Npg[:, 2, :] = -w[:, None] * phi
    Ngg = (phi * w[:, None]).T @ phi
    bg = -(phi * (w * v)[:, None]).sum(axis=0)
    phig, hd, hs = _gcp_dem(problem, dem, corr)
    rg = hd + phig @ state.dem_bias[terms] - hs
    Ngg = Ngg + phig.T @ phig / sigma_dem ** 2
    bg = bg - phig.T @ rg / sigma_dem ** 2
    wp = 1.0 / corr.prior_sigma[terms] ** 2
    Ngg = Ngg + np.diag(wp)
    bg = bg - wp * state.dem_bias[terms]
    return Npg, Ngg, bg


def _correction_terms(problem, dem, state, corr, weighted, sol):
    """For the variance components: the GCP height differences to the
    corrected DEM (metres) and the traces by which the estimated correction
    takes redundancy from the DEM group (the camera part left out, as for
    the points), or None without a correction."""
    if corr is None or not sol.d_global.size:
        return None
    terms = list(corr.terms)
    phig, hd, hs = _gcp_dem(problem, dem, corr)
    d = hs - (hd + phig @ state.dem_bias[terms])
    Q = sol.global_cofactor
    w = 1.0 / problem.sigmas.dem ** 2
    phi = corr.design(state.lon, state.lat)[weighted]
    # A point's DEM observation has leverage s on its own height (s = w
    # times the height cofactor of the point block) and (1 - s)^2 w phi' Q phi
    # more through the correction: a height the DEM holds (s near 1, weak
    # geometry) leaves the correction nothing to take.
    lev = w * sol.Npp_inv[weighted, 2, 2]
    t_points = float(w * np.sum((1.0 - lev) ** 2 * np.einsum("pi,ij,pj->p", phi, Q, phi)))
    t_gcp = float(w * np.einsum("pi,ij,pj->", phig, Q, phig))
    return d, t_points, t_gcp


def _correction_result(problem, dem, state, corr, sol, sigma0) -> DemCorrection:
    terms = list(corr.terms)
    est = np.full(3, np.nan)
    sig = np.full(3, np.nan)
    est[terms] = state.dem_bias[terms]
    sig[terms] = sigma0 * np.sqrt(np.diag(sol.global_cofactor))
    phig, hd, hs = _gcp_dem(problem, dem, corr)
    after = hs - (hd + phig @ state.dem_bias[terms])
    return DemCorrection(lon0=corr.lon0, lat0=corr.lat0, estimate=est, sigma=sig,
                         applied=np.where(np.isfinite(est), est, 0.0), n_gcp=int(hs.size),
                         residual_rms=float(np.sqrt(np.mean(after ** 2))) if hs.size else np.nan)


def finish(method, problem, dem, state, sol, history, status, reason, warnings, timings,
           precision, models, sigma_dem, exclude=None) -> AdjustmentResult:
    """Residuals, flags, sigma0, precision and DEM shares at ``state``, with
    ``sol`` the normal equations of the last step."""
    lin = linearise(problem, state, jacobians=False)
    r = lin.r
    z, _ = standardised(problem, r)
    flagged = z > FLAG_K
    if exclude is not None:
        flagged = flagged | exclude
    sigma = problem.obs_sigma()
    inl = ~flagged
    k = len(problem.bias_model.active)
    ctl = problem.role == Role.CONTROL
    models = np.asarray(models)
    on_dem = (models == PointModel.ON_DEM) & ~ctl
    weighted = (models == PointModel.DEM_WEIGHTED) & ~ctl
    dims = 2 if np.all(on_dem | ctl) else 3
    n_dem_obs = 0
    vtpv_dem = 0.0
    if weighted.any():
        _, _, v, g, ok = dem_observations(problem, dem, state, weighted, sigma_dem)
        n_dem_obs = int(ok.sum())
        vtpv_dem = float(np.sum((v[ok] / sigma_dem) ** 2))
    n_eq = 2 * int(inl.sum()) + problem.n_images * k + dims * int(ctl.sum()) + n_dem_obs
    n_unk = problem.n_images * k + 3 * problem.n_points - int(on_dem.sum()) \
        - (int(ctl.sum()) if dims == 2 else 0)
    dof = max(n_eq - n_unk, 1)
    vtpv = float(np.sum((r[inl] / sigma[inl, None]) ** 2)) + vtpv_dem
    sigma0 = float(np.sqrt(vtpv / dof))
    share = np.where(on_dem, 1.0, 0.0)
    components = None
    if sol is not None and weighted.any():
        used = np.ones(problem.n_obs, bool) if exclude is None else ~exclude
        components = _components(problem, dem, state, sol, r, used, on_dem, weighted, sigma_dem)
        infl = np.einsum("pi,pij,pj->p", g, sol.Npp_inv, g) / sigma_dem ** 2
        share = np.where(weighted & ok, np.clip(infl, 0.0, 1.0), share)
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
        if on_dem.any() or dims == 2:
            # Heights read from the DEM: its error plus the slope times the
            # planimetric uncertainty.
            _, ge, gn = _dem_slopes(dem, state)
            g = np.stack([ge, gn], axis=1)
            var = sigma_dem ** 2 + np.einsum("pi,pij,pj->p", g, C_point[:, :2, :2], g)
            point_sigma[on_dem, 2] = np.sqrt(var[on_dem])
            if dims == 2:
                point_sigma[ctl, 2] = problem.sigmas.gcp_height
    timings = dict(timings, precision_s=time.perf_counter() - t0)
    return AdjustmentResult(method=method, state=state, status=status,
                            iterations=len(history), reason=reason, history=tuple(history),
                            residuals=r, sigma0=sigma0, bias_sigma=bias_sigma,
                            point_sigma=point_sigma, flagged=flagged, std_residual=z,
                            warnings=tuple(warnings), timings=timings, dem_share=share,
                            components=components)


def _components(problem, dem, state, sol, r, used, on_dem, weighted, sigma_dem, B=None,
                correction=None, A=None):
    """:class:`VarianceComponents` of a 3D solution ``sol`` at ``state``;
    with the point Jacobians ``B`` (M, 2, 3) and the bias Jacobians ``A``
    (M, 2, 6) the surveyed points' image measurements get a group of their
    own. ``correction`` (from
    ``_correction_terms``) adds the GCP height differences to the DEM group
    and takes the correction's share of its redundancy.

    Redundancies are n - tr(Q N_g) per group g (Q the inverse normal
    matrix). Where the camera system and the points are small enough
    (``_exact_cofactors``) Q is exact; else each point's covariance is the
    inverse of its own normal block and the bias variances are the
    diagonal of S^-1 (``bias_variances``), the image group getting the
    remainder of the unknowns."""
    sigma = problem.obs_sigma()
    omega_img = float(np.sum((r[used] / sigma[used, None]) ** 2))
    surveyed = (problem.role[problem.obs_point] != Role.TIE) & used
    N_dem, _, v, g, ok = dem_observations(problem, dem, state, weighted, sigma_dem)
    omega_dem = float(np.sum((v[ok] / sigma_dem) ** 2))
    Nprior, _ = point_priors(problem, state, 3)
    Nprior = Nprior + N_dem
    Nprior[on_dem, 2, 2] += 1.0
    active = list(problem.bias_model.active)
    k = len(active)
    exact = _exact_cofactors(sol) if B is not None else None
    if exact is not None:
        Sinv, Qpp, T = exact
        q = np.diag(Sinv).copy()
    else:
        Qpp, q = sol.Npp_inv, bias_variances(sol)
    t_points = float(np.einsum("pij,pji->", Qpp, Nprior))
    t_dem = float(np.einsum("pij,pji->", Qpp, N_dem))
    sb = problem.sigmas.bias_vector()[active]
    wb = np.tile(1.0 / sb ** 2, problem.n_images)
    linear = np.tile(np.isin(active, (1, 2, 4, 5)), problem.n_images)
    t_bias = float(np.sum(wb * q))
    t_lin = float(np.sum((wb * q)[linear]))
    b = state.bias[:, active].ravel()
    omega_lin = float(np.sum((b ** 2 * wb)[linear]))
    n_lin = int(linear.sum())
    n_unknowns = sol.S.shape[0] + 3 * problem.n_points
    n_img = 2 * int(used.sum())
    n_dem = int(ok.sum())
    r_img = n_img - (n_unknowns - t_points - t_bias)
    omega_srv = r_srv = 0.0
    n_srv = 0
    if B is not None:
        pt, im = problem.obs_point, problem.obs_image
        w = 1.0 / sigma ** 2
        lev = np.zeros(problem.n_obs)
        Q_obs = Qpp[pt]
        if exact is not None:
            S_jj = Sinv.reshape(problem.n_images, k, problem.n_images, k)[im, :, im, :]
            T_pj = T.reshape(problem.n_points, 3, problem.n_images, k)[pt, :, im, :]
        for row in range(2):
            b_r = B[:, row]
            lev += w * np.einsum("mi,mij,mj->m", b_r, Q_obs, b_r)
            if exact is not None:
                # Partials of this row by the active bias parameters.
                a_r = A[:, row, active]
                lev += w * (np.einsum("mi,mij,mj->m", a_r, S_jj, a_r)
                            - 2.0 * np.einsum("mi,mij,mj->m", b_r, T_pj, a_r))
        if exact is not None:
            r_img = n_img - float(np.sum(lev[used]))
        if surveyed.any():
            n_srv = 2 * int(surveyed.sum())
            omega_srv = float(np.sum((r[surveyed] / sigma[surveyed, None]) ** 2))
            r_srv = n_srv - float(np.sum(lev[surveyed]))
    r_dem = n_dem - t_dem
    if correction is not None:
        d, t_pc, t_gcp = correction
        omega_dem += float(np.sum((d / sigma_dem) ** 2))
        r_dem += d.size - t_pc - t_gcp
        n_dem += d.size
    return VarianceComponents(omega_img=omega_img, r_img=r_img,
                              omega_dem=omega_dem, r_dem=r_dem, n_img=n_img, n_dem=n_dem,
                              omega_lin=omega_lin, r_lin=n_lin - t_lin, n_lin=n_lin,
                              omega_srv=omega_srv, r_srv=r_srv, n_srv=n_srv)


#: Largest product (camera unknowns) x (point unknowns) for which the
#: redundancies use the exact inverse normal matrix (a dense camera-point
#: block of that many values, 160 MB at the limit).
EXACT_COFACTORS_MAX = 20_000_000


def _exact_cofactors(sol):
    """Exact cofactor blocks of a 3D solution, or None when too large:
    S^-1 (n, n), the point blocks Q_pp (P, 3, 3) and T = G S^-1 (3P, n),
    with G = Npp^-1 Npe, so that the camera-point cofactors are -T^T."""
    n = sol.S.shape[0]
    P, d, _ = sol.Npp_inv.shape
    if d != 3 or n > EXACT_INVERSE_MAX or n * P * d > EXACT_COFACTORS_MAX:
        return None
    Sinv, Qpp = covariances(sol, 1.0)
    G = (_block_diag(sol.Npp_inv) @ sol.Nep.T).tocsr()
    T = np.asarray(G @ Sinv)
    return Sinv, Qpp, T


#: Reduced camera systems up to this size get the exact diagonal of their
#: inverse; larger ones a stochastic estimate.
EXACT_INVERSE_MAX = 1500
#: Probes of the stochastic estimate (seeded: the same figures every run).
DIAGONAL_PROBES = 64


def bias_variances(sol) -> np.ndarray:
    """Diagonal of the inverse reduced camera system S^-1 (cofactors of the
    bias parameters, pixels^2 per unit weight), shape (I*k,).

    Exact (one solve per unknown) up to EXACT_INVERSE_MAX unknowns; above,
    the unbiased estimate mean(z * S^-1 z) over DIAGONAL_PROBES seeded
    Rademacher vectors z (one solve per probe). Only its weighted sums over many
    parameters are used (the redundancies), where the estimate's scatter
    averages out."""
    n = sol.S.shape[0]
    if n <= EXACT_INVERSE_MAX:
        return np.diag(sol.lu.solve(np.eye(n))).copy()
    rng = np.random.default_rng(0)
    Z = rng.choice([-1.0, 1.0], size=(n, DIAGONAL_PROBES))
    return np.mean(Z * sol.lu.solve(Z), axis=1)
