"""The DEM's error seen by the rays: where a block's rays intersect its tie
points, the scatter of the DEM about the intersected heights is a measure of
the DEM's error that does not depend on the weight the DEM is given.

The adaptive method starts its DEM sigma from it (when it is larger than the
sigma given): started from too small a sigma, the DEM heights hold the
points, the robust stage flags the measurements that disagree with them, and
the variance components settle on the part of the DEM's error that the
linear bias terms cannot absorb, far below the error itself (a flat DEM
under a stereo block: 28 m estimated for 196 m).

Heights in metres above the WGS84 ellipsoid.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np

from ..data.block import Problem, Role, State
from ..geometry.dem import Dem
from .bundle import (BundleSettings, IllConditionedError, bundle_adjustment,
                     intersection_models, weak_points)
from .convergence import Geometry, point_geometry
from .kernel import HUBER_K, Hooks, IterationSettings, PointModel, iterate
from .normal import point_covariances
from .start import free_network, vendor_reference

#: Fewest intersected points for a scatter.
MIN_POINTS = 10
#: The fit keeps every surveyed point and at most
#: max(SAMPLE_POINTS, SAMPLE_PER_IMAGE x images) tie points (a seeded
#: sample): the scatter is a statistic, and on national blocks the fit over
#: every tie point would cost as much as the adjustment.
SAMPLE_POINTS = 5000
SAMPLE_PER_IMAGE = 5
#: The bundle fit converges to this multiple of the default thresholds, in
#: at most MAX_ITERATIONS: the scatter is a start value, refined by the
#: variance components.
TOLERANCE = 10.0
MAX_ITERATIONS = 10
#: Points whose predicted height sigma gives the rays' datum sigma, at most
#: (a seeded sample beyond): a median, and each costs solves with the
#: reduced system's factor.
DATUM_POINTS = 200
#: MAD to standard deviation of a normal distribution.
MAD_TO_SIGMA = 1.4826
#: The DEM's offset from a free network's datum is the mean of the
#: differences within this many robust sigmas of their median.
CLIP = 3.0


@dataclass(frozen=True)
class DemScatter:
    """The DEM about the rays' intersections.

    Attributes
    ----------
    sigma : float
        Metres: the DEM's error, the scatter less the intersections' own
        noise (:func:`dem_sigma`).
    offset : float
        Metres: the median of those differences (the DEM's offset against the
        block's vertical datum).
    n_points : int
        Intersected tie and check points it was taken over.
    points : ndarray of int
        Their indices in the problem.
    scatter : float
        Metres: robust standard deviation (1.4826 x the median absolute
        deviation about the median) of DEM height minus intersected height.
    ray_sigma : float
        Metres: the median of the intersections' own height sigmas (the
        images held, at the tie-point measurement sigma given).
    vendor_sigma : float or None
        Metres, for a free network: the median predicted height sigma of
        those points under the bias priors alone (no datum conditions), the
        precision of the vertical datum the vendor's RPCs give the block.
    heights : ndarray, shape (n, 3) or None
        lon, lat (degrees) and the intersected height (metres above the
        ellipsoid) of those points.
    datum_sigma : float or None
        Metres, for a block with GCPs (when asked for): the median predicted
        height sigma of those points in the fit, the precision of the
        vertical datum the GCPs give the rays (each point's own noise
        included, so it does not understate it).
    """

    sigma: float
    offset: float
    n_points: int
    points: np.ndarray
    scatter: float
    ray_sigma: float
    vendor_sigma: Optional[float] = None
    heights: Optional[np.ndarray] = None
    datum_sigma: Optional[float] = None


def sharp_points(problem: Problem, geo: Geometry,
                 settings: BundleSettings = BundleSettings()) -> np.ndarray:
    """(P,) True for the points the rays intersect (:func:`bundle.weak_points`
    false) with a height sigma, the images held and at the tie-point
    measurement sigma given, no larger than the DEM sigma given: their
    intersections see their heights at least as well as the DEM is said
    to. Weaker intersections measure their own noise, and the images'
    uncertainty that no per-point sigma carries."""
    unit = geo.height_unit if geo.height_unit is not None else np.inf
    return ~weak_points(problem, geo, settings) & \
        (problem.sigmas.image_tp * unit <= problem.sigmas.dem)


def dem_scatter(problem: Problem, dem: Dem, state: State,
                exclude: Optional[np.ndarray] = None,
                settings: BundleSettings = BundleSettings(),
                geo: Optional[Geometry] = None, datum_sigma: bool = False
                ) -> Optional[DemScatter]:
    """The DEM's scatter about the heights a bundle adjustment intersects,
    over the tie and check points whose rays intersect them (largest
    intersection angle at least ``settings.min_angle``, a well-conditioned
    normal block: :func:`bundle.weak_points`) with a height sigma, the
    images held, no larger than the DEM sigma given; less the intersections' own
    predicted noise; None when the bundle refuses the block or fewer than
    MIN_POINTS are intersected. In a free network a second fit without
    datum conditions (the bias priors hold the block) gives the vendor
    datum's height sigma (``vendor_sigma``). ``state`` is the
    start (lon, lat in degrees, h in metres above the ellipsoid); ``exclude``
    (M,) measurements left out; ``geo`` the points' geometry at ``state``
    (:func:`convergence.point_geometry`), where the caller has it;
    ``datum_sigma``: in a block with GCPs, also the precision of the
    vertical datum they give the rays (``DemScatter.datum_sigma``).
    The fit is robust (Huber) and loosely converged."""
    free = problem.role != Role.CONTROL
    geo = point_geometry(problem, state) if geo is None else geo
    weak = weak_points(problem, geo, settings)
    seen = free & sharp_points(problem, geo, settings)
    if int(seen.sum()) < MIN_POINTS:
        return None
    problem, state, exclude, seen, original = _sample(problem, state, exclude, seen)
    base = IterationSettings()
    free_net = not np.any(problem.role == Role.CONTROL)
    it = settings.iteration
    loose = replace(it, max_iterations=min(it.max_iterations, MAX_ITERATIONS),
                    tol_plane=base.tol_plane * TOLERANCE, tol_height=base.tol_height * TOLERANCE,
                    tol_bias=base.tol_bias * TOLERANCE, huber_k=HUBER_K, precision=False)

    def bundle(iteration):
        return bundle_adjustment(problem, dem, replace(settings, iteration=iteration), state,
                                 exclude=exclude)
    try:
        fit = bundle(loose)
    except IllConditionedError:
        return None
    s = fit.state
    idx = np.nonzero(seen)[0]
    d = dem.sample(s.lon[idx], s.lat[idx]) - s.h[idx]
    ok = np.isfinite(d)
    if int(ok.sum()) < MIN_POINTS:
        return None
    idx, d = idx[ok], d[ok]
    offset = float(np.median(d))
    scatter = robust_sigma(d, offset)
    # The intersections' own height noise, the images held (the sigma of
    # the tie-point measurements as given), is in the scatter.
    noise = problem.sigmas.image_tp * geo.height_unit[original[idx]]
    vendor = None
    if free_net:
        # Without the datum conditions the bias priors alone hold the block:
        # its points' height sigmas are then the vendor datum's precision.
        free = bundle(replace(loose, datum=False, precision=True))
        if free.point_sigma is not None:
            vendor = float(np.median(free.point_sigma[idx, 2]))
    heights = datum = None
    if datum_sigma and not free_net:
        heights, datum = _rays_datum(problem, dem, s, exclude, weak[original], idx, loose)
    return DemScatter(sigma=dem_sigma(d - offset, noise), offset=offset, n_points=int(d.size),
                      points=original[idx], scatter=scatter, ray_sigma=float(np.median(noise)),
                      vendor_sigma=vendor, heights=heights, datum_sigma=datum)


def unmeasured_note(problem: Problem, geo: Geometry,
                    settings: BundleSettings = BundleSettings()) -> str:
    """Why :func:`dem_scatter` gave no scatter (it returned None), for the
    log: the count of tie and check points whose rays see their heights
    (:func:`sharp_points`) against MIN_POINTS, or the fit's failure;
    ``geo`` the points' geometry at the start."""
    n = int(np.sum((problem.role != Role.CONTROL) & sharp_points(problem, geo, settings)))
    if n < MIN_POINTS:
        why = (f"{n} tie or check points whose rays see their heights at least as well as the "
               f"DEM sigma given, {MIN_POINTS} needed")
    else:
        why = (f"the bundle fit of the {n} points whose rays see their heights failed, or "
               f"fewer than {MIN_POINTS} of them lie on the DEM")
    return f"sigma_DEM not measured from the rays' intersections: {why}"


def _rays_datum(problem, dem, state, exclude, weak, idx, loose):
    """The heights the rays alone intersect at the points ``idx`` (of
    ``problem``, the sample, from ``state``, the fit with every point;
    ``weak`` (P,) its points the rays do not intersect,
    :func:`bundle.weak_points`), (n, 3) lon, lat in degrees and h in metres above the
    ellipsoid, and their vertical datum's sigma (metres: the median
    predicted height sigma of at most DATUM_POINTS of them, a seeded sample,
    each point's own noise included, so it does not understate it); (None,
    None) where the fit fails.

    The fit leaves out the points the rays do not intersect: on the DEM,
    they would carry its offset into the images' biases and so into the
    intersected heights, which are to measure it."""
    sub, st, ex, _, kept = _subset(problem, state, exclude, np.zeros(problem.n_points, bool),
                                   ~weak)
    at = np.searchsorted(kept, idx)
    pick = at if at.size <= DATUM_POINTS else np.sort(
        np.random.default_rng(0).choice(at, DATUM_POINTS, replace=False))
    got = {}

    def grab(sol, sigma0):
        got["var"] = point_covariances(sol, pick, sigma0 ** 2, axis=2)
    try:
        fit = iterate(sub, dem, np.full(sub.n_points, PointModel.FREE),
                      replace(loose, precision=False), st, "bundle", exclude=ex,
                      hooks=Hooks(at_solution=grab))
    except (np.linalg.LinAlgError, RuntimeError):
        # A singular reduced system (SuperLU's RuntimeError): no datum sigma.
        return None, None
    if "var" not in got:
        return None, None
    s = fit.state
    return (np.stack([s.lon[at], s.lat[at], s.h[at]], axis=1),
            float(np.median(np.sqrt(np.maximum(got["var"], 0.0)))))


def dem_sigma(residual: np.ndarray, noise: np.ndarray) -> float:
    """Metres: the DEM's sigma s for which DEM minus intersected height
    (``residual``, about its median) over sqrt(s^2 + noise^2), ``noise`` each
    intersection's own height sigma, has the median absolute value of a
    standard normal variable (0.6745): a robust maximum-likelihood estimate
    that lets each point count by its own noise. Zero where the noise alone
    explains the scatter."""
    target = 1.0 / MAD_TO_SIGMA
    a = np.abs(residual)
    n2 = np.square(noise)

    def med(s):
        return float(np.median(a / np.sqrt(s * s + n2 + 1e-300)))
    if med(0.0) <= target:
        return 0.0
    lo, hi = 0.0, max(float(np.max(a)), 1e-6)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if med(mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def robust_sigma(d: np.ndarray, centre: float) -> float:
    """1.4826 x the median absolute deviation of ``d`` about ``centre``."""
    return MAD_TO_SIGMA * float(np.median(np.abs(d - centre)))


def _sample(problem: Problem, state: State, exclude: Optional[np.ndarray], seen: np.ndarray):
    """The problem, state, exclusions and ``seen`` mask on every surveyed
    point and a seeded sample of the tie points (see SAMPLE_POINTS), and the
    kept points' indices in ``problem``."""
    tie = np.nonzero(problem.role == Role.TIE)[0]
    n_keep = max(SAMPLE_POINTS, SAMPLE_PER_IMAGE * problem.n_images)
    if tie.size <= n_keep:
        return problem, state, exclude, seen, np.arange(problem.n_points)
    rng = np.random.default_rng(0)
    keep = np.ones(problem.n_points, bool)
    keep[tie] = False
    keep[rng.choice(tie, n_keep, replace=False)] = True
    return _subset(problem, state, exclude, seen, keep)


def _subset(problem: Problem, state: State, exclude: Optional[np.ndarray], seen: np.ndarray,
            keep: np.ndarray):
    """The problem, state, exclusions and ``seen`` mask on the points
    ``keep`` (bool (P,)), and their indices in ``problem``."""
    new_index = np.cumsum(keep) - 1
    obs = keep[problem.obs_point]
    sub = replace(problem, point_ids=problem.point_ids[keep], role=problem.role[keep],
                  survey=problem.survey[keep], obs_point=new_index[problem.obs_point[obs]],
                  obs_image=problem.obs_image[obs], sample=problem.sample[obs],
                  line=problem.line[obs], obs_row=problem.obs_row[obs])
    st = State(state.bias.copy(), state.lon[keep], state.lat[keep], state.h[keep],
               state.dem_bias.copy())
    return (sub, st, None if exclude is None else exclude[obs], seen[keep],
            np.nonzero(keep)[0])


@dataclass(frozen=True)
class DatumShift:
    """A free network's vertical datum moved towards the DEM's.

    Attributes
    ----------
    metres : float
        Added to the vendor datum's heights.
    offset : float
        Metres: the DEM's mean offset from the vendor datum at the
        intersected points.
    vendor_sigma : float
        Metres: the vendor datum's sigma the move weighed it with
        (:func:`vendor_variance`).
    prior_sigma : float
        Metres: the one the bias priors predict (``DemScatter.vendor_sigma``).
    dem_sigma : float
        Metres: the DEM's (``DemScatter.sigma``).
    """

    metres: float
    offset: float
    vendor_sigma: float
    prior_sigma: float
    dem_sigma: float


def vertical_datum_shift(reference: np.ndarray, dem: Dem, scatter: DemScatter
                         ) -> Optional[DatumShift]:
    """How far to move the heights of a free network's datum (``reference``
    (P, 3): lon, lat in degrees, h in metres above the ellipsoid, the
    vendor's intersection) so that its vertical datum is the
    minimum-variance combination of the vendor's and the DEM's: the DEM's
    mean offset from the reference at the intersected points (those within
    CLIP scatters of the median), its sigma taken as the DEM's error (a
    DEM's bias is of the order of its error), weighted by v / (v + sigma^2),
    v the vendor datum's variance (:func:`vendor_variance`). None without a
    vendor sigma or an intersected point on the DEM."""
    if scatter.vendor_sigma is None:
        return None
    p = scatter.points
    d = dem.sample(reference[p, 0], reference[p, 1]) - reference[p, 2]
    d = d[np.isfinite(d)]
    if d.size == 0:
        return None
    # The mean, as the datum conditions hold the mean correction, over the
    # differences within CLIP robust sigmas of the median (blunders apart).
    med = float(np.median(d))
    keep = np.abs(d - med) <= CLIP * max(scatter.scatter, 1e-9)
    offset = float(np.mean(d[keep]))
    v, w = vendor_variance(offset, scatter.vendor_sigma, scatter.sigma), scatter.sigma ** 2
    return DatumShift(metres=offset * v / (v + w), offset=offset, vendor_sigma=float(np.sqrt(v)),
                      prior_sigma=scatter.vendor_sigma, dem_sigma=scatter.sigma)


def vendor_variance(offset: float, vendor_sigma: float, dem_sigma: float) -> float:
    """Square metres: the variance of a free network's vertical datum as the
    vendor's RPCs give it. The bias priors predict ``vendor_sigma``
    (metres); the DEM's offset from that datum (``offset``, metres) is one
    observation of the two datums' difference, of variance vendor +
    ``dem_sigma``^2. Where the offset is larger than the two sigmas explain,
    the vendor's error is larger than its prior says (level-1A images,
    biases beyond the prior): its variance is then the one the offset shows,
    offset^2 - dem_sigma^2 (the maximum-likelihood estimate from one
    observation), never less than the prior's."""
    return max(vendor_sigma ** 2, offset ** 2 - dem_sigma ** 2)


def free_network_datum(problem: Problem, dem: Dem, state: State, settings: IterationSettings,
                       rays: Optional[DemScatter], geo: Optional[Geometry] = None
                       ) -> Tuple[Optional[np.ndarray], Optional[DatumShift]]:
    """The adaptive method's datum of a free network (:func:`start.vendor_reference`,
    (P, 3): lon, lat in degrees, h in metres above the ellipsoid): the
    vendor's intersection with the sharp points (:func:`sharp_points`)
    intersected and the others on the DEM, its heights moved by
    :func:`vertical_datum_shift` where ``rays`` is given; and that move
    (None where none was made). (None, None) when the block has GCPs or ``settings.datum`` is
    off. ``geo``: the points' geometry at ``state``, where the caller has it."""
    if not settings.datum or not free_network(problem):
        return None, None
    geo = point_geometry(problem, state) if geo is None else geo
    datum = vendor_reference(problem, dem, intersection_models(~sharp_points(problem, geo)),
                             state, settings)
    shift = None
    if datum is not None and rays is not None:
        shift = vertical_datum_shift(datum, dem, rays)
        if shift is not None:
            datum[:, 2] += shift.metres
    return datum, shift
