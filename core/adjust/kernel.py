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
planimetric parametrisation their height is the surveyed one). A GCP from a
reference orthoimage (``Problem.is_reference``) has surveyed plane
coordinates only: its height was read from the DEM, so where the method
observes DEM heights (``DEM_WEIGHTED``) it is one of those observations,
weighted, corrected and declustered as the DEM's other heights
(:func:`dem_weighted`), and elsewhere its DEM height is its height prior. The image
measurements have weights 1 / sigma_px^2 (``Problem.obs_sigma``), the bias
parameters their priors (``Sigmas.bias_vector``).

A method hands the kernel what only it needs as :class:`Hooks`: a re-weighting
of the observation groups between steps (the adaptive method's variance
components), global unknowns observed with the DEM heights (its DEM
correction), weight factors of the DEM heights. The kernel calls them with a
:class:`Step` and imports none of their modules.

Results are immutable (:class:`AdjustmentResult`, with a :class:`Status`
code); a later stage (L1 refinement, blunder removal, variance components)
returns a new result.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Optional, Protocol, Tuple

import numpy as np

from .. import checks
from ..data.block import Problem, Role, State, apply_point_step, linearise
from ..errors import CancelledError, ConvergenceError
from ..geometry import detmath as dm
from ..geometry.dem import Dem
from ..geometry.geodesy import metres_per_degree
from .normal import SchurSolution, _Columns, covariances, invert_small, solve_step
from .result import AdjustmentResult, Status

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


@dataclass(frozen=True)
class IterationSettings:
    """Settings of the iteration, shared by every method: each method's
    settings carry one as ``iteration`` beside their own fields, and the
    kernel (:func:`iterate`) takes it as it is. Every value is checked
    here: a bad one raises :class:`errors.SettingsError` naming it.

    Attributes
    ----------
    max_iterations : int
        Most iterations (in the L1 refinement: linear programs).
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

    def __post_init__(self):
        checks.positive_integer(self, "max_iterations")
        for name in ("tol_plane", "tol_height", "tol_bias"):
            checks.positive_number(self, name)
        checks.positive_number(self, "huber_k", optional=True)
        checks.boolean(self, "precision")
        checks.boolean(self, "datum")


@dataclass(frozen=True)
class Step:
    """What the kernel hands a method's hooks: a solved step's normal
    equations and the state they were formed at.

    Attributes
    ----------
    problem : Problem
        With the a-priori sigmas in force.
    dem, observed_dem : Dem
        The DEM as given to :func:`iterate` and as the DEM-weighted points
        observe it (with the global terms applied); heights in metres above
        the WGS84 ellipsoid.
    state : State
    sol : SchurSolution
        Normal equations of the step.
    r : ndarray, shape (M, 2)
        Image residuals at ``state`` (pixels).
    used : ndarray of bool, shape (M,)
        Measurements not excluded.
    on_dem, weighted : ndarray of bool, shape (P,)
        Points whose height is read from the DEM, and points with a DEM
        height observation (GCPs in neither).
    B, A : ndarray, shape (M, 2, 3) and (M, 2, 6), or None
        The point and bias Jacobians of the step (None at the finish).
    global_terms : GlobalTerms or None
        The global unknowns estimated in this run.
    """

    problem: Problem
    dem: Dem
    observed_dem: Dem
    state: State
    sol: SchurSolution
    r: np.ndarray
    used: np.ndarray
    on_dem: np.ndarray
    weighted: np.ndarray
    B: Optional[np.ndarray] = None
    A: Optional[np.ndarray] = None
    global_terms: Optional["GlobalTerms"] = None


class GlobalTerms(Protocol):
    """Global unknowns added to the DEM height of every DEM-weighted point
    (metres), estimated with the adjustment; their values are
    ``state.dem_bias[terms]``."""

    terms: Tuple[int, ...]

    def corrected(self, dem: Dem, coeffs: np.ndarray) -> Dem:
        """``dem`` as the points observe it with coefficients ``coeffs`` (3,)."""

    def normals(self, problem: Problem, dem: Dem, state: State, v: np.ndarray, ok: np.ndarray,
                sigma_dem: float):
        """(Npg, Ngg, bg) for ``solve_step``'s ``globals_``, from the points'
        DEM residuals ``v`` (P,) where ``ok`` and the terms' own observations."""

    def summary(self, problem: Problem, dem: Dem, state: State, sol: SchurSolution,
                sigma0: float) -> Any:
        """What the result carries as ``dem_correction``."""


@dataclass(frozen=True)
class Hooks:
    """The pieces of a method that the kernel calls without knowing them.

    Attributes
    ----------
    reweigh : callable(problem, Step) -> (problem, settled), optional
        Called from the second iteration on with the last step at the
        current state; returns the problem with new a-priori sigmas (image
        measurements, DEM heights in metres, bias priors) and whether they
        have settled. The iteration converges only once they have; the
        result then carries the final sigmas (``sigma_px``, ``sigma_dem``).
    global_terms : GlobalTerms, optional
        Estimated with the adjustment (3D parametrisations with DEM-weighted
        points only); the result's ``dem_correction`` is their ``summary``.
    dem_factor : ndarray, shape (P,), optional
        Factors of the DEM heights' weights in the iterations; at the end
        every point is intersected again with the image parameters held and
        its DEM height at full weight (:func:`intersect_points`): the factors
        limit what the DEM heights of many close points tell about the
        images, not what each tells about its own point.
    components : callable(Step) -> object, optional
        Called at the solution when there are DEM-weighted points; what it
        returns is the result's ``components``.
    at_solution : callable(SchurSolution, float), optional
        Called at the solution with the last step's normal equations and
        sigma0, for precisions the result does not carry (of chosen points,
        say).
    """

    reweigh: Optional[Callable[[Problem, Step], Tuple[Problem, bool]]] = None
    global_terms: Optional[GlobalTerms] = None
    dem_factor: Optional[np.ndarray] = None
    components: Optional[Callable[[Step], Any]] = None
    at_solution: Optional[Callable[[Any, float], None]] = None


NO_HOOKS = Hooks()


def newton_ready(out, last):
    """True when the Huber outlier masks ``out`` and ``last`` (M, 2) differ in
    fewer than NEWTON_SWITCH of the outliers."""
    if out is None or last is None:
        return False
    return np.count_nonzero(out != last) <= NEWTON_SWITCH * max(np.count_nonzero(out), 1)


def robust_step(problem, state, lin, A, B, sigma, huber_k, it, last_out, exclude=None,
                should_stop=None, min_inside=1, Npp_extra=None, bpp_extra=None, globals_=None,
                dem_heights=None):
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
    DEM heights), ``dem_heights`` (P,) the points they observe
    (:func:`point_priors`); ``globals_`` global unknowns (see ``solve_step``).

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
    Npp, bpp = point_priors(problem, state, B.shape[2], dem_heights)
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


def dem_weighted(problem: Problem, models: np.ndarray) -> np.ndarray:
    """Points with a DEM height observation, shape (P,) bool: those of
    ``models`` (PointModel per point) ``DEM_WEIGHTED`` except the surveyed
    GCPs. A reference GCP's height is the DEM's at its lon, lat: it is
    observed as the DEM's other heights are, not held as a survey."""
    ctl = problem.role == Role.CONTROL
    return (np.asarray(models) == PointModel.DEM_WEIGHTED) & (~ctl | problem.is_reference())


def point_priors(problem: Problem, state: State, dims: int,
                 dem_heights: Optional[np.ndarray] = None):
    """Prior normal blocks and right-hand sides of the points, shapes (P, d, d)
    and (P, d), d = 2 (planimetry) or 3: the GCPs' surveyed coordinates as
    weighted observations, and a vanishing ridge that keeps a point whose
    measurements are all excluded solvable (it then stays where it is).
    Reference GCPs in ``dem_heights`` (P,) bool, optional (points with a
    DEM height observation, :func:`dem_weighted`) have no height prior."""
    P = problem.n_points
    Npp = np.tile(1e-9 * np.eye(dims)[None], (P, 1, 1))
    bpp = np.zeros((P, dims))
    ctl = np.nonzero(problem.role == Role.CONTROL)[0]
    if ctl.size:
        mx, my = metres_per_degree(state.lat[ctl])
        resid = [(problem.survey[ctl, 0] - state.lon[ctl]) * mx,
                 (problem.survey[ctl, 1] - state.lat[ctl]) * my,
                 problem.survey[ctl, 2] - state.h[ctl]]
        plane, height = problem.control_sigmas()
        w_h = 1 / height[ctl] ** 2
        if dem_heights is not None:
            # Surveyed heights stay, whatever else observes them.
            w_h = np.where(dem_heights[ctl] & problem.is_reference()[ctl], 0.0, w_h)
        w = [1 / plane[ctl] ** 2] * 2 + [w_h]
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
    in docs/results.md); on nadir-only blocks it makes no difference (the rays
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
        Npp, bpp = point_priors(problem, state, 3, weighted)
        Nd, bd, _, _, _ = dem_observations(problem, dem, state, weighted, sigma_dem)
        cols = _Columns(w)
        Npp = Npp + Nd + cols.normal_sum(problem.obs_point, lin.B, lin.B, problem.n_points)
        bpp = bpp + bd + cols.vec_sum(problem.obs_point, lin.B, lin.r, problem.n_points)
        Q = invert_small(Npp)
        dp = np.einsum("pij,pj->pi", Q, bpp)
        apply_point_step(state, dp[:, 0], dp[:, 1], dp[:, 2])
        if np.max(dm.hypot(dp[:, 0], dp[:, 1]), initial=0.0) < tol_plane \
                and np.max(np.abs(dp[:, 2]), initial=0.0) < tol_height:
            break
    return state, Q


@dataclass(frozen=True)
class PointLayout:
    """How the points of a problem are parametrised for ``models`` (P,).

    Attributes
    ----------
    ctl : ndarray of bool, shape (P,)
        The GCPs.
    on_dem : ndarray of bool, shape (P,)
        The points other than GCPs whose height is read from the DEM
        (``PointModel.ON_DEM``: two unknowns, east and north in metres).
    weighted : ndarray of bool, shape (P,)
        The points with a DEM height observation (:func:`dem_weighted`),
        none in planimetry.
    dims : int
        2 where every point is a GCP or on the DEM (planimetry: GCP heights
        held), else 3 (east, north, up in metres; a point on the DEM keeps
        its third unknown at zero).
    """

    ctl: np.ndarray
    on_dem: np.ndarray
    weighted: np.ndarray
    dims: int


def point_layout(problem: Problem, models: np.ndarray) -> PointLayout:
    """The :class:`PointLayout` of ``problem`` for ``models`` (PointModel
    per point, shape (P,))."""
    models = np.asarray(models)
    ctl = problem.role == Role.CONTROL
    on_dem = (models == PointModel.ON_DEM) & ~ctl
    weighted = dem_weighted(problem, models)
    dims = 2 if np.all(on_dem | ctl) else 3
    # In planimetry (every point a GCP or on the DEM) GCP heights are held.
    weighted = weighted & (dims == 3)
    return PointLayout(ctl=ctl, on_dem=on_dem, weighted=weighted, dims=dims)


def _point_partials(problem: Problem, dem: Dem, state: State, lin, lay: PointLayout):
    """Partials (M, 2, dims) of the image measurements (pixels) by the
    points' unknowns (east, north[, up], metres): ``lin.B`` with the DEM's
    slope (metres per metre, at ``state``) folded into east and north for
    the points on the DEM, whose third unknown (in 3D) has no partial."""
    p = problem.obs_point
    on_dem = lay.on_dem
    if on_dem.any():
        _, ge, gn = _dem_slopes(dem, state)
        ge, gn = np.where(on_dem, ge, 0.0), np.where(on_dem, gn, 0.0)
        slope = np.stack([ge[p], gn[p]], axis=1)[:, None, :]
    else:
        slope = np.zeros((1, 1, 2))
    if lay.dims == 2:
        return lin.B[:, :, :2] + lin.B[:, :, 2:3] * slope
    if not on_dem.any():
        return lin.B
    # A point on the DEM keeps its third unknown at zero (unit ridge,
    # no measurement sees it): its height follows the DEM instead.
    B = lin.B.copy()
    B[:, :, :2] += lin.B[:, :, 2:3] * slope
    B[:, :, 2] = np.where(on_dem[p][:, None], 0.0, B[:, :, 2])
    return B


def _point_observations(problem: Problem, dem: Dem, obs_dem: Dem, state: State,
                        lay: PointLayout, corr, datum, used, dem_factor):
    """The observations of a step beyond the image measurements: the DEM
    heights' normals of the points (P, 3, 3) and right-hand sides (P, 3)
    (``obs_dem`` read at ``state``, sigma ``problem.sigmas.dem`` in metres,
    weight factors ``dem_factor``; a unit ridge on the third unknown of the
    points on the DEM), the global unknowns' normals (the DEM correction
    ``corr``, or a free network's ``datum`` conditions), and the DEM
    heights' residuals (metres). (None, None, None, None) in planimetry
    without a datum."""
    sigma_dem = problem.sigmas.dem
    Nx = bx = glob = None
    dem_v = None
    if lay.dims == 3:
        Nx, bx, v, _, ok = dem_observations(problem, obs_dem, state, lay.weighted, sigma_dem,
                                            dem_factor)
        dem_v = v[ok]
        Nx[lay.on_dem, 2, 2] += 1.0
        if corr is not None:
            glob = corr.normals(problem, dem, state, v, ok, sigma_dem)
    if datum is not None:
        # Points seen by one accepted ray are soft along it: the
        # conditions would move them instead of the block.
        views = np.bincount(problem.obs_point[used], minlength=problem.n_points)
        glob = datum_constraints(state, datum, lay.dims, lay.on_dem | lay.ctl, views < 2)
    return Nx, bx, glob, dem_v


def _apply_step(problem: Problem, dem: Dem, state: State, sol, lay: PointLayout, active,
                corr, warn: list):
    """Applies the step ``sol`` to ``state`` in place: the biases (pixels),
    the DEM correction's terms, the points (metres east, north, up), the
    heights of the points on the DEM read again (metres above the
    ellipsoid; a point that moved off the DEM keeps its last height, with a
    warning added to ``warn``). Returns the largest point correction in
    plane, height change (the DEM correction's terms included) and bias
    correction: metres, metres, pixels."""
    on_dem = lay.on_dem
    state.bias[:, active] += sol.d_bias
    if corr is not None:
        state.dem_bias[list(corr.terms)] += sol.d_global
    d_up = sol.d_point[:, 2] if lay.dims == 3 else None
    apply_point_step(state, sol.d_point[:, 0], sol.d_point[:, 1], d_up)
    dh = np.zeros(problem.n_points)
    if lay.dims == 3:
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
    return step, max_dh, bias_step


def _stop_rule(settings: IterationSettings, history: list, stalled: int, settled: bool):
    """``(status, reason)`` where the iteration ends after the last record
    of ``history`` (its largest corrections: metres in plane, metres in
    height, pixels of bias; the RMS residual in pixels), None where it goes
    on. ``stalled``: the iterations in a row the objective hardly fell;
    ``settled``: the re-weighting (if any) has settled."""
    last = history[-1]
    it, step, rms = last["iteration"], last["max_point_step_m"], last["rms_px"]
    if step < settings.tol_plane and last["max_dh_m"] < settings.tol_height and \
            last["max_bias_step_px"] < settings.tol_bias and settled:
        return Status.CONVERGED, (
            f"converged: point corrections below {settings.tol_plane:g} m, height "
            f"changes below {settings.tol_height:g} m, bias corrections below "
            f"{settings.tol_bias:g} px")
    if stalled >= OBJECTIVE_STALL and settled and step < 1e3 * settings.tol_plane:
        return Status.CONVERGED, (
            f"converged: the objective fell by less than {OBJECTIVE_TOL:g} of its "
            f"standard deviation in {OBJECTIVE_STALL} iterations; the largest point "
            f"correction was still {step:.3g} m (single points creeping, e.g. "
            "blunders)")
    if it > DIVERGENCE_AFTER and rms > DIVERGENCE_FACTOR * history[0]["rms_px"]:
        return Status.DIVERGED, \
            "diverging: the residuals grow; check the measurements and the DEM"
    return None


def _conclude(method: str, problem: Problem, dem: Dem, state: State, sol, history, status,
              reason, warn, settings: IterationSettings, models, lay: PointLayout, corr,
              exclude, hooks: Hooks, t0: float) -> AdjustmentResult:
    """The result at the end of the iterations (:func:`finish`), after each
    point intersected again with the image parameters held where the DEM
    heights had weight factors (their shares in the points' heights then
    from those solutions); the hooks' ``at_solution`` called; the DEM
    correction's summary and the re-weighted sigmas (pixels, metres) added.
    ``dem`` as given to :func:`iterate` (metres above the ellipsoid);
    ``t0`` its start (``time.perf_counter``, seconds)."""
    used = np.ones(problem.n_obs, bool) if exclude is None else ~exclude
    obs_dem = dem if corr is None else corr.corrected(dem, state.dem_bias)
    Q = None
    if hooks.dem_factor is not None and lay.dims == 3:
        state, Q = intersect_points(problem, obs_dem, state, ~used, lay.weighted,
                                    problem.sigmas.dem, settings.tol_plane, settings.tol_height)
    t_it = time.perf_counter() - t0
    timings = {"iterations_s": t_it, "per_iteration_s": t_it / max(len(history), 1)}
    result = finish(method, problem, obs_dem, state, sol, history, status, reason, warn, timings,
                    settings.precision, models, problem.sigmas.dem, exclude, hooks.components)
    if hooks.at_solution is not None and sol is not None:
        hooks.at_solution(sol, result.sigma0)
    if Q is not None:
        # The share of the DEM in each intersected point's height, from its
        # own normals (the image parameters held).
        ok = lay.weighted & np.isfinite(obs_dem.sample(state.lon, state.lat))
        share = np.clip(Q[:, 2, 2] / problem.sigmas.dem ** 2, 0.0, 1.0)
        result = replace(result, dem_share=np.where(ok, share, result.dem_share))
    if corr is not None and sol is not None:
        result = replace(result, dem_correction=corr.summary(problem, dem, state, sol,
                                                             result.sigma0))
    if hooks.reweigh is not None:
        result = replace(result, sigma_px=float(problem.sigmas.image_tp),
                         sigma_dem=float(problem.sigmas.dem), sigmas=problem.sigmas)
    return result


def iterate(problem: Problem, dem: Dem, models: np.ndarray, settings: IterationSettings,
            state: State, method: str, progress: Optional[Callable[[float], bool]] = None,
            exclude: Optional[np.ndarray] = None, warnings=(),
            datum: Optional[np.ndarray] = None, hooks: Hooks = NO_HOOKS) -> AdjustmentResult:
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
    hooks : Hooks
        What the method adds to the iteration (see :class:`Hooks`).

    Raises
    ------
    ConvergenceError
        When the normal equations become singular.
    CancelledError
    """
    t0 = time.perf_counter()
    state = state.copy()
    models = np.asarray(models)
    lay = point_layout(problem, models)
    on_dem = lay.on_dem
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
    min_inside = 1 if lay.dims == 2 else 2
    reweigh = hooks.reweigh
    settled = reweigh is None
    corr = hooks.global_terms if lay.dims == 3 and lay.weighted.any() else None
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
        B = _point_partials(problem, dem, state, lin, lay)
        obs_dem = dem if corr is None else corr.corrected(dem, state.dem_bias)
        if reweigh is not None and sol is not None:
            problem, settled = reweigh(problem, Step(problem, dem, obs_dem, state, sol, lin.r,
                                                     used, on_dem, lay.weighted, B, lin.A, corr))
            sigma = problem.obs_sigma()
        Nx, bx, glob, dem_v = _point_observations(problem, dem, obs_dem, state, lay, corr,
                                                  datum, used, hooks.dem_factor)
        A = lin.A if active == list(range(lin.A.shape[2])) else lin.A[:, :, active]
        sol, last_out = robust_step(problem, state, lin, A, B, sigma,
                                    settings.huber_k, it, last_out, exclude, stop, min_inside,
                                    Nx, bx, glob, lay.weighted)
        if not (np.all(np.isfinite(sol.d_point)) and np.all(np.isfinite(sol.d_bias))):
            raise ConvergenceError(
                f"The {method} adjustment became singular (a point or an image without enough "
                "observations to fix it); check the measurements.")
        step, max_dh, bias_step = _apply_step(problem, dem, state, sol, lay, active, corr, warn)
        rms = float(np.sqrt(np.mean(lin.r ** 2)))
        # The loss the step was computed for: Huber from the second
        # iteration on, as in robust_step.
        f = objective(lin.r, sigma, used, settings.huber_k if it > 1 else None, dem_v,
                      problem.sigmas.dem)
        history.append({"iteration": it, "rms_px": rms, "max_point_step_m": step,
                        "max_dh_m": max_dh, "max_bias_step_px": bias_step, "objective": f})
        if len(history) >= 3 and \
                history[-2]["objective"] - f < OBJECTIVE_TOL * np.sqrt(used.sum()):
            stalled += 1
        else:
            stalled = 0
        if progress is not None and progress(it / settings.max_iterations):
            raise CancelledError(f"{method.capitalize()} adjustment cancelled.")
        ended = _stop_rule(settings, history, stalled, settled)
        if ended is not None:
            status, reason = ended
            break
    return _conclude(method, problem, dem, state, sol, history, status, reason, warn, settings,
                     models, lay, corr, exclude, hooks, t0)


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


def finish(method, problem, dem, state, sol, history, status, reason, warnings, timings,
           precision, models, sigma_dem, exclude=None, components=None) -> AdjustmentResult:
    """Residuals, flags, sigma0, precision and DEM shares at ``state``, with
    ``sol`` the normal equations of the last step; ``components`` is
    :attr:`Hooks.components`."""
    lin = linearise(problem, state, jacobians=False)
    r = lin.r
    z, _ = standardised(problem, r)
    flagged = z > FLAG_K
    if exclude is not None:
        flagged = flagged | exclude
    sigma = problem.obs_sigma()
    inl = ~flagged
    k = len(problem.bias_model.active)
    lay = point_layout(problem, models)
    ctl, on_dem, weighted, dims = lay.ctl, lay.on_dem, lay.weighted, lay.dims
    n_dem_obs = 0
    vtpv_dem = 0.0
    if weighted.any():
        _, _, v, g, ok = dem_observations(problem, dem, state, weighted, sigma_dem)
        n_dem_obs = int(ok.sum())
        vtpv_dem = float(np.sum((v[ok] / sigma_dem) ** 2))
    # A reference GCP with a DEM height observation has no height prior.
    n_eq = 2 * int(inl.sum()) + problem.n_images * k + dims * int(ctl.sum()) + n_dem_obs \
        - int(np.sum(ctl & weighted))
    n_unk = problem.n_images * k + 3 * problem.n_points - int(on_dem.sum()) \
        - (int(ctl.sum()) if dims == 2 else 0)
    dof = max(n_eq - n_unk, 1)
    vtpv = float(np.sum((r[inl] / sigma[inl, None]) ** 2)) + vtpv_dem
    sigma0 = float(np.sqrt(vtpv / dof))
    share = np.where(on_dem, 1.0, 0.0)
    comp = None
    if sol is not None and weighted.any():
        if components is not None:
            used = np.ones(problem.n_obs, bool) if exclude is None else ~exclude
            comp = components(Step(problem, dem, dem, state, sol, r, used, on_dem, weighted))
        infl = np.einsum("pi,pij,pj->p", g, sol.Npp_inv, g) / sigma_dem ** 2
        share = np.where(weighted & ok, np.clip(infl, 0.0, 1.0), share)
    # A reference GCP held at its DEM height: the share of that prior.
    held = problem.is_reference() & ~weighted
    if held.any():
        if dims == 2:
            share = np.where(held, 1.0, share)
        elif sol is not None:
            prior = sol.Npp_inv[:, 2, 2] / problem.control_sigmas()[1] ** 2
            share = np.where(held, np.clip(prior, 0.0, 1.0), share)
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
                point_sigma[ctl, 2] = problem.control_sigmas()[1][ctl]
    timings = dict(timings, precision_s=time.perf_counter() - t0)
    return AdjustmentResult(method=method, state=state, status=status,
                            iterations=len(history), reason=reason, history=tuple(history),
                            residuals=r, sigma0=sigma0, bias_sigma=bias_sigma,
                            point_sigma=point_sigma, flagged=flagged, std_residual=z,
                            warnings=tuple(warnings), timings=timings, dem_share=share,
                            components=comp)


