"""Adaptive block adjustment: 3D points with DEM heights as observations.

Every tie and check point has three unknowns, and its DEM height is one more
observation ``h = DEM(lon, lat) + c`` with weight 1 / sigma_DEM^2; the image
measurements have weights 1 / sigma_px^2. The same estimator serves every
geometry without the user choosing:

* under weak convergence (same camera, adjacent scenes) the rays hardly see a
  height, the DEM observation holds it, and the solution is that of the
  planar adjustment;
* under strong convergence (stereo) the rays outweigh the DEM, which only
  steadies the weakest points: the solution is that of the bundle
  adjustment with the DEM as a weak prior;
* a mixed block gets each point's height from wherever its information is.

Steps:

1. The DEM correction ``c``: an offset, and a tilt where the GCPs find one
   significant, from the GCP heights by least squares and applied as far
   as significant (:func:`fit_dem_correction`); or (``dem_correction=
   DemCorrectionMode.JOINT``) estimated with the adjustment, from the GCP
   heights and the points whose rays see their heights, under a weak
   zero-mean prior. With fewer than three GCPs the DEM is the height datum
   and is not corrected. Where the rays intersect the points (a bundle
   adjustment accepts the block), sigma_DEM starts from the DEM's scatter
   about the intersected heights when that is larger than the one given
   (:mod:`dem_scatter`), and a free network's datum is the vendor's
   intersection as the bundle adjustment holds it. With 3 GCPs or more
   the rays measure the DEM's offset too, and it is taken from the GCPs
   and the rays together (:func:`dem_correction.with_rays_offset`).
2. A robust stage that finds blunders: Huber iterations (and, with
   ``robust=Robust.L1``, L1 programs from their result); measurements with
   standardised residuals above the flag threshold are left out.
3. Least squares on the accepted measurements, with sigma_px, sigma_DEM and
   the prior sigma of the linear bias terms estimated from the data by
   variance component estimation (the problem's values are only the
   start): the image residuals, the DEM residuals of the points and of the
   GCPs, and the linear bias terms give their group's sigma, each weighted
   square divided by its group's redundancy, to a fixed point.
4. With those sigmas held, least squares once more in which the DEM heights
   of points closer than ``dem_cluster`` (2 km) weigh together like one
   (:func:`dem_correction.dem_declustering`): a DEM's error is correlated over such
   distances, and thousands of matched tie points would otherwise count its
   error thousands of times in the image parameters (figures in docs/results.md).
   Every point is then intersected with the image parameters held and its
   own DEM height at full weight.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np

from .. import checks
from ..data.block import Problem, Role, State
from ..errors import SettingsError
from ..geometry.dem import CorrectedDem, Dem
from .bias_choice import choose_bias_model, quick_fit
from .convergence import Geometry, point_geometry
from .dem_scatter import DemScatter, dem_scatter, free_network_datum, unmeasured_note
from .dem_correction import (DemCorrection, DemCorrectionMode, DemCorrectionModel, RaysOffset,
                             correction_model, dem_declustering, dem_error_correlation_length,
                             gcp_dem_heights, missing_correction_note, with_rays_offset)
from .kernel import (FLAG_K, L1_FLAG_K, Hooks, IterationSettings, PointModel, dem_weighted,
                     iterate, standardised)
from .result import AdjustmentResult
from .start import FREE_NETWORK_NOTE, free_network, initial_state
from .weights import step_components

#: Smallest redundancy of a group of observations for its sigma to be
#: estimated; with less it keeps its start value. The start values get no
#: prior weight beyond that: a few degrees of freedom for them pulled the
#: estimates towards often wrong starts and made the check points worse.
MIN_REDUNDANCY = 3.0
#: GCPs from which the prior of the linear bias terms is a variance
#: component (fewer cannot fix the block's scale and rotation).
MIN_GCPS_DATUM = 3
#: Sigmas are limited to this factor of their start values (either way).
MAX_SIGMA_FACTOR = 20.0
#: The robust stage and a free network's datum are made again (at most
#: SIGMA_ROUNDS times) when the estimated sigma_DEM is more than this factor
#: above the one they weighed the DEM with.
DEM_SIGMA_GROWTH = 2.0
SIGMA_ROUNDS = 3
#: The robust stage converges to this multiple of the thresholds, in at
#: most ROBUST_MAX_ITERATIONS: it only has to tell blunders from good
#: measurements, and on real blocks a few down-weighted points can creep on
#: for many iterations while no flag changes.
ROBUST_TOLERANCE = 10.0
ROBUST_MAX_ITERATIONS = 10


class Robust(enum.Enum):
    """The adaptive method's blunder search before least squares (step 2).

    HUBER: Huber iterations; measurements with standardised residuals above
    FLAG_K are left out. L1: the Huber iterations, then the L1 programs
    from their result (flags above L1_FLAG_K). NONE: no search.
    """

    HUBER = "huber"
    L1 = "l1"
    NONE = "none"


@dataclass(frozen=True)
class AdaptiveSettings:
    """Settings of the adaptive adjustment.

    Attributes
    ----------
    iteration : IterationSettings
        Of each least-squares stage (``max_iterations``, ``tol_plane``,
        ``tol_height``, ``tol_bias``, ``precision``); ``huber_k`` is the
        robust stage's and the free network's vendor solution's (the later
        stages are plain least squares); ``datum``: hold a free network in
        the vendor's datum.
    robust : Robust
        The blunder search before least squares (step 2).
    estimate_sigmas : bool
        Estimate sigma_px, sigma_DEM and the prior sigma of the linear bias
        terms by variance component estimation.
    max_rounds : int
        Estimates of the variance components (one per iteration) after which
        they are taken as settled.
    tol_sigma : float
        Relative change of every sigma below which the estimation stops.
    dem_correction : DemCorrectionMode
        The block's DEM correction (3 GCPs or more; step 1).
    dem_cluster : float
        Metres: the DEM heights of the points within this distance of each
        other weigh, together, like one in the last least-squares stage
        (step 4, skipped when no two points are that close); 0 skips it.
    choose_bias_model : bool
        Take ``problem.bias_model`` as the richest candidate and choose the
        block's model by the GCPs' leave-one-out error
        (:func:`bias_choice.choose_bias_model`); False keeps it as given.
    sigma_dem_from_rays : bool
        With ``estimate_sigmas``: where the block's rays intersect its
        points, start sigma_DEM from the DEM's scatter about the intersected
        heights when that is larger than the sigma given
        (:func:`dem_scatter.dem_scatter`).
    """

    iteration: IterationSettings = IterationSettings()
    robust: Robust = Robust.HUBER
    estimate_sigmas: bool = True
    max_rounds: int = 10
    tol_sigma: float = 0.01
    dem_correction: DemCorrectionMode = DemCorrectionMode.GCPS
    dem_cluster: float = 2000.0
    choose_bias_model: bool = True
    sigma_dem_from_rays: bool = True

    def __post_init__(self):
        checks.instance(self, "iteration", IterationSettings)
        checks.member(self, "robust", Robust)
        checks.boolean(self, "estimate_sigmas")
        checks.positive_integer(self, "max_rounds")
        checks.positive_number(self, "tol_sigma")
        checks.member(self, "dem_correction", DemCorrectionMode)
        checks.non_negative_number(self, "dem_cluster")
        checks.boolean(self, "choose_bias_model")
        checks.boolean(self, "sigma_dem_from_rays")
        if self.robust is not Robust.NONE and self.iteration.huber_k is None:
            raise SettingsError(
                f"AdaptiveSettings.robust is {self.robust} but iteration.huber_k is None: the "
                "robust stage needs a Huber threshold (or robust=Robust.NONE).")


def _with_sigmas_from(problem: Problem, start, f_tie: float, f_surveyed: float,
                      sigma_dem: float, sigma_linear: float, sigma_shift: float) -> Problem:
    """``problem`` with the image sigmas of tie and surveyed points ``f_tie``
    and ``f_surveyed`` times ``start``'s, the DEM sigma ``sigma_dem``
    (metres), the prior sigma of the linear bias terms ``sigma_linear``
    (pixels at the image edge) and that of the shifts ``sigma_shift``
    (pixels)."""
    return replace(problem, sigmas=replace(start, image_tp=start.image_tp * f_tie,
                                           image_gcp=start.image_gcp * f_surveyed,
                                           dem=sigma_dem, bias_linear=sigma_linear,
                                           bias=sigma_shift))


def _component(omega, r, sigma, start, bound=None, group="", prior=False):
    """New sigma of a group from its weighted square ``omega`` (at
    ``sigma``) and redundancy ``r``: sigma * sqrt(omega / r), within
    MAX_SIGMA_FACTOR of the start value; ``sigma`` where r < MIN_REDUNDANCY.
    Where the limit binds, ``(group, "above")`` or ``(group, "below")`` is
    added to the set ``bound``: the limit guards the iteration, and a group
    held at its upper limit has a wrong model, which the run then names; one
    held at its lower limit fits the data far better than its start value
    says (a DEM made from the same images), which the run says too. A
    ``prior`` group (bias terms) at its lower limit is not named: its terms
    are then simply not in the data, and held near zero."""
    if r < MIN_REDUNDANCY:
        return float(sigma)
    new = sigma * np.sqrt(omega / r)
    lo, hi = start / MAX_SIGMA_FACTOR, start * MAX_SIGMA_FACTOR
    if bound is not None and new > hi:
        bound.add((group, "above"))
    if bound is not None and new < lo and not prior:
        bound.add((group, "below"))
    return float(np.clip(new, lo, hi))


class _VarianceEstimator:
    """The ``reweigh`` hook of ``kernel.iterate``: new sigmas of the image
    measurements of tie points and of surveyed points, of the DEM
    heights and of the priors of the linear bias terms, from the weighted
    squares and redundancies of their groups, the DEM group including the
    GCP height differences to the corrected DEM (each a DEM observation at a
    known height). Each sigma^2 is omega * sigma^2 / r (``_component``).
    The linear terms' group makes the bias model adapt: where
    the data show no scale or rotation per image, their sigma shrinks and
    the affine model acts as a shift; where they do, it grows (it is most of
    the method's planimetric gain on blocks with few GCPs; see docs/results.md).
    Settled when every sigma changes by less than ``tol`` (relative) in one
    estimate, or after ``max_rounds``."""

    def __init__(self, problem, tol, max_rounds, gcp_fit=None, dem=None):
        self.start = problem.sigmas
        self.tol, self.max_rounds = tol, max_rounds
        # Without GCPs to fix scale and rotation, the priors of the linear
        # terms hold the block's datum: their sigma is not estimated (on the
        # SPOT-7 pair, a free network of 115k tie points, it grew to its
        # limit and the block diverged).
        self.gcps_fix_datum = int(np.sum(problem.role == Role.CONTROL)) >= MIN_GCPS_DATUM
        self.gcps_fix_shift = bool(np.any(problem.role == Role.CONTROL))
        # With a DEM correction fixed from the GCPs, their height
        # differences to the corrected DEM join the DEM group, with the
        # correction's effective parameters taken from its redundancy.
        self.gcp = np.zeros(0)
        self.r_gcp = 0.0
        if gcp_fit is not None:
            _, _, g_h, g_dem = gcp_dem_heights(problem, dem)
            d = g_h - g_dem
            est = np.nan_to_num(gcp_fit.estimate)
            n_par = float(np.sum(np.where(est != 0, gcp_fit.applied / np.where(
                est != 0, est, 1.0), 0.0)))
            if d.size - n_par >= MIN_REDUNDANCY:
                self.gcp, self.r_gcp = d, d.size - n_par
        self.rounds, self.settled, self.dem_fixed = 0, False, False
        self.bound = set()

    def __call__(self, problem, step):
        # Once settled the sigmas are kept: the iteration then converges as
        # plain Gauss-Newton instead of following every last change of the
        # sigmas (linearly, each step a third of the last on the benchmark
        # blocks).
        if self.settled:
            return problem, True
        c = step_components(step, with_groups=True)
        self.rounds += 1
        s = problem.sigmas
        f_img = s.image_tp / self.start.image_tp
        f_srv = s.image_gcp / self.start.image_gcp
        # Tie points and surveyed points (measured by hand) are two groups
        # when the surveyed group has redundancy of its own; else one.
        if c.n_srv and c.r_srv >= MIN_REDUNDANCY and c.r_img - c.r_srv >= MIN_REDUNDANCY:
            f_new = _component(c.omega_img - c.omega_srv, c.r_img - c.r_srv, f_img, 1.0,
                               self.bound, "tie-point measurements")
            f_srv_new = _component(c.omega_srv, c.r_srv, f_srv, 1.0, self.bound,
                                   "GCP and check-point measurements")
        else:
            f_new = _component(c.omega_img, c.r_img, f_img, 1.0, self.bound,
                               "image measurements")
            f_srv_new = f_new * f_srv / f_img
        s_dem = s.dem
        omega = c.omega_dem + float(np.sum((self.gcp / s_dem) ** 2))
        r_dem = c.r_dem + self.r_gcp
        if r_dem >= MIN_REDUNDANCY:
            s_new = _component(omega, r_dem, s_dem, self.start.dem, self.bound, "DEM heights")
        else:
            s_new, self.dem_fixed = s_dem, True
        s_lin = s.bias_linear
        lin_new = _component(c.omega_lin, c.r_lin, s_lin, self.start.bias_linear, self.bound,
                             "linear bias terms", prior=True) \
            if c.n_lin and self.gcps_fix_datum else s_lin
        # The shifts' prior only keeps the normal equations regular; where
        # the vendor's biases are larger (level-1A images: tens to a hundred
        # pixels) it must not hold them back, so with a GCP to fix the
        # block's position it grows to the estimated shifts' spread. It is
        # never made tighter than given: it is no information on the shifts.
        s_sh = s.bias
        sh_new = max(_component(c.omega_shift, c.r_shift, s_sh, self.start.bias, self.bound,
                                "bias shifts", prior=True),
                     self.start.bias) if c.n_shift and self.gcps_fix_shift else s_sh
        self.settled = all(abs(a / b - 1) < self.tol for a, b in (
            (f_new, f_img), (f_srv_new, f_srv), (s_new, s_dem), (lin_new, s_lin),
            (sh_new, s_sh))) or self.rounds >= self.max_rounds
        return _with_sigmas_from(problem, self.start, f_new, f_srv_new, s_new, lin_new,
                                 sh_new), self.settled


def _cluster_note(cluster, radius):
    """The reason's words on step 4: how many DEM heights shared their
    weight, and the most within one radius."""
    shared = int(np.sum(cluster < 1.0))
    return (f"then least squares with the DEM heights of points within {radius:.0f} m weighing "
            f"together ({shared} point(s) share, up to {int(round(1.0 / cluster.min()))} within "
            "one radius), each also by its share in its point's height, and the points "
            "intersected with their DEM heights at full weight: ")


def _step4_weights(problem, final, dem, factor, dem_cluster, free):
    """Step 4's weight factors of the DEM heights (P,), the declustering
    part of them and its radius (metres), from the least-squares result
    ``final``: the correlation length of the DEM's error where the rays see
    heights (else ``dem_cluster``), and each height's share in its point's
    height. ``factor`` is the declustering at ``dem_cluster``, kept where
    the shares are unknown; ``free`` (P,) the points with a DEM height
    observation (``kernel.dem_weighted``)."""
    radius, cluster = dem_cluster, factor
    if dem_cluster > 0 and final.dem_share is not None:
        measured = dem_error_correlation_length(final.state, dem, free & (final.dem_share < 0.5))
        if measured is not None:
            radius = measured
            cluster = dem_declustering(final.state, free, radius)
        # Where the rays see a point's height its DEM height adds little to
        # the point and, through the point, pulls the image parameters with
        # the DEM's correlated error: it weighs by its share in the point's
        # height (one where the DEM holds the height).
        factor = cluster * np.where(free, np.clip(final.dem_share, 0.0, 1.0), 1.0)
    return factor, cluster, radius


def _estimator_warnings(estimator, problem):
    """What the variance component estimation has to say: a sigma_DEM kept
    at its start, components that did not settle, sigmas at their limit."""
    out = []
    if estimator.dem_fixed:
        out.append(f"sigma_DEM kept at its start value {problem.sigmas.dem:.2f} m: the block's "
                   "rays hardly see heights and too few GCPs measure the DEM error.")
    if not estimator.settled:
        out.append(f"Variance components not settled after {estimator.rounds} estimates; the "
                   "last ones are used.")
    above = sorted(g for g, side in estimator.bound if side == "above")
    below = sorted(g for g, side in estimator.bound if side == "below")
    if above:
        out.append("The sigma of the " + " and of the ".join(above)
                   + f" reached its limit ({MAX_SIGMA_FACTOR:g} times its start value) and was "
                   "held there: the data do not fit that group's model (blunders, a DEM in "
                   "another datum or unit, biases beyond the bias model); check it.")
    if below:
        out.append("The sigma of the " + " and of the ".join(below)
                   + f" reached its limit (a {MAX_SIGMA_FACTOR:g}th of its start value) and was "
                   "held there: the data fit far better than the sigma given (a DEM made from "
                   "these images, measurements finer than stated); a smaller sigma given lets "
                   "them count as they are.")
    return out


@dataclass
class _Step1:
    """Step 1's findings, before any adjustment.

    Attributes
    ----------
    fit : DemCorrection or None
        The DEM correction fitted to the GCPs (offset in metres, tilts in
        metres per km east and north about ``lon0, lat0`` in degrees), its
        offset from the GCPs and the rays together where ``rays_offset``.
    model : DemCorrectionModel or None
        The correction's terms for the kernel when it is estimated with the
        adjustment (``DemCorrectionMode.JOINT``).
    work_dem : Dem
        The DEM the stages observe: heights in metres above the WGS84
        ellipsoid, the GCP-fitted correction applied.
    geo : Geometry or None
        The points' geometry (intersection angles, conditions) at the start.
    rays : DemScatter or None
        The DEM's scatter about the heights the rays intersect (metres).
    rays_offset : RaysOffset or None
        How the offset was taken from the GCPs and the rays together.
    """

    fit: Optional[DemCorrection]
    model: Optional[DemCorrectionModel]
    work_dem: Dem
    geo: Optional[Geometry]
    rays: Optional[DemScatter]
    rays_offset: Optional[RaysOffset]


def _step1_dem(problem: Problem, dem: Dem, settings: AdaptiveSettings, state: State,
               exclude: np.ndarray) -> _Step1:
    """Step 1: the DEM correction from the GCPs (``state.dem_bias`` set to
    the applied one, in place: metres, metres per km east and north) and
    what the rays see of the DEM at the start ``state`` (lon, lat in
    degrees, h in metres above the WGS84 ellipsoid); ``dem`` as given,
    ``exclude`` (M,) the measurements left out."""
    iteration = settings.iteration
    fit, model = correction_model(problem, dem, state) \
        if settings.dem_correction is not DemCorrectionMode.NONE else (None, None)
    work_dem = dem
    if settings.dem_correction is DemCorrectionMode.GCPS:
        model = None
        if fit is not None:
            state.dem_bias = fit.applied.copy()
            work_dem = CorrectedDem(dem, fit.lon0, fit.lat0, fit.applied)
    # The points' geometry (intersection angles, conditions) at the start,
    # for the DEM's scatter and a free network's datum.
    from_rays = settings.sigma_dem_from_rays and settings.estimate_sigmas
    geo = point_geometry(problem, state) \
        if from_rays or (iteration.datum and free_network(problem)) else None
    from_gcps = settings.dem_correction is DemCorrectionMode.GCPS and fit is not None
    rays = dem_scatter(problem, work_dem, state, exclude, geo=geo, datum_sigma=from_gcps) \
        if from_rays else None
    rays_offset = None
    if from_gcps:
        # Where the rays see heights they measure the DEM's offset too.
        fit, rays_offset = with_rays_offset(fit, problem, dem, rays, (state.lon, state.lat))
        if rays_offset is not None:
            rays = replace(rays, offset=rays.offset + float(state.dem_bias[0] - fit.applied[0]))
            state.dem_bias = fit.applied.copy()
            work_dem = CorrectedDem(dem, fit.lon0, fit.lat0, fit.applied)
    return _Step1(fit=fit, model=model, work_dem=work_dem, geo=geo, rays=rays,
                     rays_offset=rays_offset)


@dataclass
class _Run:
    """What the stages of one adaptive adjustment share.

    ``dem`` is the DEM as given and ``work_dem`` the one the stages observe
    (heights in metres above the WGS84 ellipsoid); ``model`` the jointly
    estimated DEM correction's terms (or None); ``models`` (P,) the points'
    :class:`kernel.PointModel`; ``datum`` a free network's datum (P, 3: lon,
    lat in degrees, h in metres) or None; ``t0`` the start
    (``time.perf_counter``, seconds). ``warnings``, ``history`` (the
    kernel's iteration records, each with its stage) and ``timings``
    (seconds) collect what the stages report; ``robust_capped`` the
    iterations of each robust stage that stopped unconverged.
    """

    settings: AdaptiveSettings
    dem: Dem
    work_dem: Dem
    model: Optional[DemCorrectionModel]
    models: np.ndarray
    progress: Optional[Callable[[float], bool]]
    t0: float
    datum: Optional[np.ndarray] = None
    warnings: list = field(default_factory=list)
    history: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    robust_capped: list = field(default_factory=list)

    def stage(self, prob, huber_k, st, ex, precision, frac0, frac1, tol=1.0, reweigh=None,
              max_iterations=None, dem_factor=None, hold_correction=False,
              components=True) -> AdjustmentResult:
        """One run of the kernel on ``prob`` from ``st``, ``ex`` (M,) left
        out: the iteration settings with their thresholds (metres, metres,
        pixels) times ``tol``, Huber at ``huber_k`` (None: least squares),
        progress reported from ``frac0`` to ``frac1``; ``reweigh`` the
        variance components' hook, ``dem_factor`` (P,) the DEM heights'
        weight factors, ``hold_correction`` to hold a jointly estimated DEM
        correction; ``components``: the variance components at the solution
        (the result's ``components``)."""
        iteration = self.settings.iteration
        ls = replace(iteration, max_iterations=iteration.max_iterations
                     if max_iterations is None else max_iterations,
                     tol_plane=iteration.tol_plane * tol, tol_height=iteration.tol_height * tol,
                     tol_bias=iteration.tol_bias * tol, huber_k=huber_k, precision=precision)
        progress = self.progress
        cb = None if progress is None else (lambda f: progress(frac0 + (frac1 - frac0) * f))
        hooks = Hooks(reweigh=reweigh, global_terms=None if hold_correction else self.model,
                      dem_factor=dem_factor,
                      components=(lambda step: step_components(step, with_groups=False))
                      if components else None)
        return iterate(prob, self.work_dem, self.models, ls, st, "adaptive", cb, ex,
                       datum=self.datum, hooks=hooks)


def _step2_robust(run: _Run, prob: Problem, st: State, exclude: np.ndarray):
    """Step 2: the state after the robust stage from ``st`` (lon, lat in
    degrees, h in metres above the ellipsoid, biases in pixels) and its
    flags (M,): the measurements it leaves out, beyond ``exclude``."""
    settings, iteration = run.settings, run.settings.iteration
    if settings.robust is Robust.NONE:
        return st, np.zeros(prob.n_obs, bool)
    # The robust stage only has to tell blunders from good measurements:
    # a loose convergence (ROBUST_TOLERANCE times the thresholds) does.
    rob = run.stage(prob, iteration.huber_k, st, exclude, False, 0.0, 0.3, ROBUST_TOLERANCE,
                    max_iterations=min(iteration.max_iterations, ROBUST_MAX_ITERATIONS),
                    components=False)
    run.history.extend(dict(h, stage="huber") for h in rob.history)
    if not rob.converged:
        run.robust_capped.append(len(rob.history))
    st = rob.state
    flags = rob.std_residual > FLAG_K
    if settings.robust is Robust.L1:
        from .l1 import L1_ITERATION, L1Settings, l1_refinement
        l1_dem = run.work_dem if run.model is None else run.model.corrected(run.dem,
                                                                            st.dem_bias)
        progress = run.progress
        # The least squares that follow hold a free network's datum.
        l1 = l1_refinement(prob, l1_dem, st, L1Settings(
            iteration=replace(L1_ITERATION, precision=False, datum=False), polish=False,
            estimate_dem_bias=False, intersect=False),
            progress=None if progress is None else (lambda f: progress(0.3 + 0.3 * f)),
            exclude=exclude)
        run.history.extend(dict(h, stage="l1") for h in l1.history)
        dem_bias = st.dem_bias.copy()
        st = l1.state.copy()
        st.dem_bias = dem_bias
        flags = standardised(prob, l1.residuals)[0] > L1_FLAG_K
        run.warnings.extend(w for w in l1.warnings if w not in run.warnings)
    run.timings["robust_s"] = time.perf_counter() - run.t0
    return st, flags & ~exclude


@dataclass
class _Steps23:
    """Steps 2 and 3's outcome: ``final`` the least-squares result,
    ``estimator`` its variance components (None when not estimated),
    ``robust_flags`` (M,) the measurements the robust stage left out,
    ``exclude`` (M,) all those left out, ``factor`` (P,) the DEM heights'
    declustering at ``dem_cluster`` and ``last`` the progress fraction where
    step 4 starts."""

    final: AdjustmentResult
    estimator: Optional[_VarianceEstimator]
    robust_flags: np.ndarray
    exclude: np.ndarray
    factor: np.ndarray
    last: float


def _steps23_least_squares(run: _Run, problem: Problem, start: State, exclude: np.ndarray,
                   gcp_group) -> _Steps23:
    """Steps 2 and 3 from the state ``start`` (degrees, metres above the
    ellipsoid, pixels), ``exclude`` (M,) left out from the start;
    ``gcp_group`` the GCP-fitted DEM correction whose GCP height
    differences join the DEM group of the variance components (or None).

    The robust stage weighs the DEM heights with the start sigma_DEM
    (metres). Where the data show the DEM to be much worse than that (a
    poor or absent DEM under rays that see heights, not found by the
    scatter of step 1), it held the points to it and flagged the
    measurements that disagreed with it: it is then made again with the
    estimated sigmas and the least squares repeated."""
    settings, iteration = run.settings, run.settings.iteration
    held = problem
    sigma_rounds = 0
    while True:
        state, robust_flags = _step2_robust(run, held, start, exclude)
        excl = exclude | robust_flags
        # Least squares on the accepted measurements; with the variance
        # components re-estimated at every iteration (from the second on),
        # and convergence only once they have settled.
        estimator = _VarianceEstimator(held, settings.tol_sigma, settings.max_rounds,
                                       gcp_group, run.work_dem) \
            if settings.estimate_sigmas else None
        t_ls = time.perf_counter()
        factor = dem_declustering(state, dem_weighted(problem, run.models), settings.dem_cluster)
        last = 1.0 if factor.min() == 1.0 else 0.9
        final = run.stage(held, None, state, excl, iteration.precision and last == 1.0, 0.6,
                          last, reweigh=estimator)
        run.history += [dict(h, stage="least squares" if not sigma_rounds else
                             "least squares, sigma_DEM again") for h in final.history]
        if final.sigmas is None or sigma_rounds >= SIGMA_ROUNDS or \
                final.sigmas.dem <= DEM_SIGMA_GROWTH * held.sigmas.dem:
            break
        sigma_rounds += 1
        held = replace(problem, sigmas=final.sigmas)
    if sigma_rounds:
        still = final.sigmas is not None and \
            final.sigmas.dem > DEM_SIGMA_GROWTH * held.sigmas.dem
        run.warnings.append(
            f"sigma_DEM estimated at {final.sigmas.dem:.2f} m, more than {DEM_SIGMA_GROWTH:g} "
            f"times the {problem.sigmas.dem:g} m started from: the robust stage was made "
            f"again with the estimate ({sigma_rounds} time(s))"
            + (f", and its last estimate was still more than {DEM_SIGMA_GROWTH:g} times the "
               f"one before at the limit of {SIGMA_ROUNDS} rounds: check the DEM (datum, unit, "
               "voids)." if still else "."))
    run.timings.update(final.timings)
    run.timings["least_squares_s"] = time.perf_counter() - t_ls
    return _Steps23(final=final, estimator=estimator, robust_flags=robust_flags,
                         exclude=excl, factor=factor, last=last)


def _step4_declustered(run: _Run, problem: Problem, ls: _Steps23) -> AdjustmentResult:
    """Step 4: least squares once more from ``ls.final`` with the sigmas it
    settled on and the DEM heights weighing by their declustering and their
    share in their points' heights (:func:`_step4_weights`; radius in
    metres); ``ls.final`` itself where no weight is below one. The result
    keeps the variance components and the DEM correction of ``ls.final``."""
    settings = run.settings
    final = ls.final
    factor, cluster, radius = _step4_weights(problem, final, run.work_dem, ls.factor,
                                             settings.dem_cluster,
                                             dem_weighted(problem, run.models))
    if not factor.min() < 1.0:
        return final
    t_dc = time.perf_counter()
    held = problem if final.sigmas is None else replace(problem, sigmas=final.sigmas)
    if run.model is not None:
        # A jointly estimated DEM correction is held: the declustered
        # weights are for the image parameters.
        run.work_dem = run.model.corrected(run.dem, final.state.dem_bias)
    # Its variance components are not asked for: the result carries those
    # the estimation settled on.
    clustered = run.stage(held, None, final.state, ls.exclude, settings.iteration.precision,
                          ls.last, 1.0, dem_factor=factor, hold_correction=True,
                          components=False)
    run.history += [dict(h, stage="declustered DEM") for h in clustered.history]
    run.timings["declustered_s"] = time.perf_counter() - t_dc
    # A least-squares stage that did not converge is not hidden by the
    # one after it.
    status = clustered.status if final.converged else final.status
    return replace(clustered, sigma_px=final.sigma_px, sigma_dem=final.sigma_dem,
                   sigmas=final.sigmas, components=final.components,
                   dem_correction=final.dem_correction, status=status,
                   reason=final.reason + "; " + _cluster_note(cluster, radius)
                   + clustered.reason,
                   warnings=final.warnings + clustered.warnings)


def _result_reason(final: AdjustmentResult, ls: _Steps23, start: _Step1, choice, datum_shift,
            scatter, given_dem: float) -> str:
    """The result's reason: the last stage's, then the variance components
    (pixels, metres), the robust stage's count, the bias model chosen, a
    free network's vertical datum shift (metres), the DEM offset from the
    GCPs and the rays (metres) and sigma_DEM's start from the rays' scatter
    (``scatter``, metres; ``given_dem`` the sigma given)."""
    estimator = ls.estimator
    n_robust = int(ls.robust_flags.sum())
    reason = final.reason
    if estimator is not None:
        reason += (f"; variance components after {estimator.rounds} estimate(s): sigma_px "
                   f"{final.sigma_px:.3f} px, sigma_DEM {final.sigma_dem:.2f} m, linear bias "
                   f"terms {final.sigmas.bias_linear:.3f} px")
    if n_robust:
        reason += f"; {n_robust} measurement(s) left out by the robust stage"
    if choice is not None:
        reason += f"; bias model {choice.reason}"
    if datum_shift is not None and datum_shift.metres:
        ds = datum_shift
        vendor = f"{ds.vendor_sigma:.2f} m" if ds.vendor_sigma <= ds.prior_sigma else (
            f"{ds.vendor_sigma:.2f} m as the DEM's offset of {ds.offset:+.2f} m shows, the bias "
            f"priors' {ds.prior_sigma:.2f} m")
        reason += (f"; the free network's vertical datum moved by {ds.metres:+.2f} m from the "
                   f"vendor's towards the DEM (their sigmas {vendor} and {ds.dem_sigma:.2f} m)")
    if start.rays_offset is not None:
        ro = start.rays_offset
        reason += (f"; DEM offset {start.fit.applied[0]:+.2f} m applied, from the GCPs' "
                   f"{ro.gcps:+.2f} +- {ro.gcps_sigma:.2f} m and the rays' {ro.rays:+.2f} +- "
                   f"{ro.rays_sigma:.2f} m together ({ro.combined:+.2f} +- {ro.sigma:.2f} m; "
                   f"{ro.independent_gcps:.1f} and {ro.independent_rays:.1f} independent "
                   f"locations at the DEM error's correlation length, "
                   f"{ro.correlation_length:.0f} m)")
    if scatter is not None:
        reason += (f"; sigma_DEM started at {scatter.sigma:.2f} m ({given_dem:g} m given): the "
                   f"DEM's scatter about the heights the rays intersect at {scatter.n_points} "
                   f"points, {scatter.scatter:.2f} m, less their own noise (median "
                   f"{scatter.ray_sigma:.2f} m)")
    return reason


def _limit_notes(problem: Problem, dem: Dem, settings: AdaptiveSettings, start: _Step1,
                 run: _Run, ls: _Steps23, given_dem: float) -> list:
    """The reason's words on the limits and rules that left a quantity
    unestimated, each with its count and the limit: the DEM correction's
    (its notes, or too few GCPs for one), the DEM's scatter from the rays
    (too few points whose rays see heights, or the scatter not above
    ``given_dem``, the DEM sigma given in metres), the linear bias terms'
    sigma (too few GCPs), a robust stage stopped at its iteration limit."""
    notes = []
    if run.robust_capped:
        notes.append(f"the robust stage stopped unconverged after {run.robust_capped[-1]} "
                     f"iterations (at most {ROBUST_MAX_ITERATIONS}, to {ROBUST_TOLERANCE:g} "
                     "times the thresholds): its flags were taken as they stood")
    if start.fit is not None:
        notes += start.fit.notes
    elif settings.dem_correction is not DemCorrectionMode.NONE:
        notes.append(missing_correction_note(problem, dem))
    rays = start.rays
    if settings.sigma_dem_from_rays and settings.estimate_sigmas and rays is None:
        notes.append(unmeasured_note(problem, start.geo))
    elif rays is not None and rays.sigma <= given_dem:
        notes.append(f"sigma_DEM started at the {given_dem:.2f} m given: the DEM's scatter "
                     f"about the rays' heights at {rays.n_points} points, less their noise, "
                     f"is {rays.sigma:.2f} m, not larger")
    n_ctl = int(np.sum(problem.role == Role.CONTROL))
    if ls.estimator is not None and 0 < n_ctl and not ls.estimator.gcps_fix_datum and \
            len(problem.bias_model.active) > 2:
        notes.append(f"the linear bias terms' sigma held at its start "
                     f"{problem.sigmas.bias_linear:g} px: {n_ctl} GCP(s), {MIN_GCPS_DATUM} "
                     "needed to estimate it")
    return [n for n in notes if n]


def adaptive_adjustment(problem: Problem, dem: Dem, settings: AdaptiveSettings = AdaptiveSettings(),
                        state: Optional[State] = None,
                        progress: Optional[Callable[[float], bool]] = None,
                        exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """Adaptive adjustment; see the module docstring.

    Parameters
    ----------
    problem : Problem
        ``problem.sigmas.image_tp`` / ``image_gcp`` (pixels) and ``dem``
        (metres) are the start values of the variance components.
    dem : Dem
        Heights in metres above the WGS84 ellipsoid.
    state : State, optional
        Start values (default: ray tracing onto the DEM).
    progress : callable(fraction) -> bool, optional
        Returning True cancels (:class:`CancelledError`).
    exclude : ndarray of bool, shape (M,), optional
        Measurements left out from the start.

    Returns
    -------
    AdjustmentResult
        method "adaptive"; ``sigma_px`` (tie-point measurements, pixels) and
        ``sigma_dem`` (metres) are the estimates, ``dem_correction`` the DEM
        correction with its sigmas, also in ``state.dem_bias``.
    """
    t0 = time.perf_counter()
    if state is None:
        state, _ = initial_state(problem, dem)
    state = state.copy()
    state.dem_bias = np.zeros(3)
    excl0 = np.zeros(problem.n_obs, bool) if exclude is None else exclude.copy()
    start = _step1_dem(problem, dem, settings, state, excl0)
    given_dem = problem.sigmas.dem
    rays = start.rays
    scatter = rays if rays is not None and rays.sigma > given_dem else None
    if scatter is not None:
        problem = replace(problem, sigmas=replace(problem.sigmas, dem=scatter.sigma))
    choice = None
    if settings.choose_bias_model:
        light_fit = quick_fit(start.work_dem, state, excl0, settings.iteration.max_iterations)
        choice = choose_bias_model(problem, light_fit, progress)
        problem = replace(problem, bias_model=choice.model)
    run = _Run(settings=settings, dem=dem, work_dem=start.work_dem, model=start.model,
               models=np.full(problem.n_points, PointModel.DEM_WEIGHTED), progress=progress,
               t0=t0)
    # A free network's datum: the vendor's intersection, the points whose
    # rays see their heights at least as well as the DEM is said to
    # intersected, the others on the DEM; its heights moved towards the DEM
    # by the two datums' precisions, where the rays intersect.
    run.datum, datum_shift = free_network_datum(problem, start.work_dem, state,
                                                settings.iteration, rays, start.geo)
    if run.datum is not None:
        run.warnings.append(FREE_NETWORK_NOTE)
    gcp_group = start.fit if settings.dem_correction is DemCorrectionMode.GCPS else None
    ls = _steps23_least_squares(run, problem, state, excl0, gcp_group)
    final = _step4_declustered(run, problem, ls)
    run.timings["iterations_s"] = time.perf_counter() - t0
    if ls.estimator is not None:
        run.warnings.extend(_estimator_warnings(ls.estimator, problem))
    reason = _result_reason(final, ls, start, choice, datum_shift, scatter, given_dem)
    reason += "".join("; " + n for n in _limit_notes(problem, dem, settings, start, run, ls,
                                                     given_dem))
    if settings.dem_correction is DemCorrectionMode.GCPS:
        final = replace(final, dem_correction=start.fit)
    return replace(final, reason=reason, warnings=tuple(run.warnings) + final.warnings,
                   timings=run.timings, history=tuple(run.history), iterations=len(run.history),
                   bias_choice=choice)
