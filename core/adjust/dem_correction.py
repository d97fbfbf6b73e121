"""The block's DEM correction: a plane c0 + c1 * east_km + c2 * north_km
(metres, metres per km) added to the DEM, fitted to the GCPs' surveyed
heights (metres above the WGS84 ellipsoid) before the adjustment and then
estimated with it, and the declustering of DEM height observations.

The adaptive method hands these pieces to the kernel; the kernel knows them
only as the global unknowns and the callbacks it is given."""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np

from ..data.block import Problem, Role, State
from ..geometry.dem import CorrectedDem, Dem
from ..geometry.geodesy import metres_per_degree

#: A coefficient of the DEM tilt is estimated only when the GCPs span at
#: least this share of the block's extent along its axis (else the tilt is
#: an extrapolation from a cluster).
TILT_SPAN = 0.5
#: GCPs needed for a DEM tilt.
TILT_GCPS = 5
#: Prior degrees of freedom of sigma_DEM in the scatter of the GCP height
#: differences: with few GCPs their scatter alone is no estimate.
PRIOR_DOF = 2.0
#: GCPs needed for a DEM correction: with two, the DEM's local error at
#: them passes for a block offset, and the correction can make heights
#: worse than the DEM's own (figures in docs/results.md).
MIN_GCPS_DEM_CORRECTION = 3


class DemCorrectionMode(enum.Enum):
    """How an adjustment corrects the DEM (with 3 GCPs or more).

    GCPS: from the GCP heights alone, by least squares, applied as far as
    significant (:func:`fit_dem_correction`). JOINT: estimated with the
    adjustment, from the GCPs and from the points whose rays see their
    heights (:func:`correction_model`). NONE: the DEM as given.
    """

    GCPS = "gcps"
    JOINT = "joint"
    NONE = "none"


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
    notes : tuple of str
        What was not estimated, and why (a tilt the GCPs do not span, the
        rays' heights that could not enter the offset), for the log and
        the report.
    """

    lon0: float
    lat0: float
    estimate: np.ndarray
    sigma: np.ndarray
    applied: np.ndarray
    n_gcp: int
    residual_rms: float
    notes: Tuple[str, ...] = ()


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

    def normals(self, problem, dem, state, v, ok, sigma_dem):
        """The kernel's global unknowns: see :func:`correction_normals`."""
        return correction_normals(problem, dem, state, self, v, ok, sigma_dem)

    def summary(self, problem, dem, state, sol, sigma0) -> "DemCorrection":
        """The estimate at the solution: see :func:`correction_result`."""
        return correction_result(problem, dem, state, self, sol, sigma0)


def dem_declustering(state: State, points: np.ndarray, radius: float) -> np.ndarray:
    """Weight factors (P,) of the DEM height observations of ``points``
    (boolean (P,)): 1 / n, with n the number of those points within
    ``radius`` metres of the point (itself included); 1 elsewhere.

    A DEM's error is correlated over hundreds of metres to kilometres, so
    the DEM heights of points close together are not independent
    observations: with these factors the points within one radius weigh,
    together, like one DEM height in the block's parameters.
    """
    out = np.ones(state.lon.size)
    sel = np.nonzero(points)[0]
    if sel.size < 2 or radius <= 0:
        return out
    out[sel] = 1.0 / neighbours(state.lon[sel], state.lat[sel], radius)
    return out


def neighbours(lon: np.ndarray, lat: np.ndarray, radius: float) -> np.ndarray:
    """(n,) float: for each location (lon, lat in degrees) the number of the
    locations within ``radius`` metres of it, itself included."""
    from scipy.spatial import cKDTree
    mx, my = metres_per_degree(float(np.mean(lat)))
    xy = np.stack([np.asarray(lon) * mx, np.asarray(lat) * my], axis=1)
    # Counts per point, independent of one another: in threads on every core.
    return np.asarray(cKDTree(xy).query_ball_point(xy, radius, return_length=True, workers=-1),
                      float)


def gcp_dem_heights(problem: Problem, dem: Dem):
    """lon, lat (degrees), surveyed height and DEM height (metres above the
    ellipsoid) of the GCPs where the DEM has a value, shape (n,) each.
    Reference GCPs, whose heights were read from the DEM, say nothing of
    its error and are left out."""
    ctl = np.nonzero((problem.role == Role.CONTROL) & ~problem.is_reference())[0]
    hd = dem.sample(problem.survey[ctl, 0], problem.survey[ctl, 1])
    ok = np.isfinite(hd)
    ctl = ctl[ok]
    return problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2], hd[ok]


def _gcp_dem(problem, dem, corr):
    """Design (n, g) and DEM height (n,) at the GCPs with a DEM value, and
    their surveyed heights (n,) (metres)."""
    lon, lat, hs, hd = gcp_dem_heights(problem, dem)
    return corr.design(lon, lat), hd, hs


def correction_normals(problem, dem, state, corr, v, ok, sigma_dem):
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


def correction_terms(problem, dem, state, corr, weighted, sol):
    """For the variance components (``corr`` the kernel step's
    ``global_terms``): the GCP height differences to the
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


def correction_result(problem, dem, state, corr, sol, sigma0) -> DemCorrection:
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


#: Prior sigma of the DEM offset, in DEM sigmas; the tilts' is that over
#: the block's half extent.
CORRECTION_PRIOR = 2.0




def fit_dem_correction(problem: Problem, dem: Dem, sigma_dem: float,
                       frame_lonlat=None) -> Optional[DemCorrection]:
    """DEM correction from the GCP heights alone, by least squares: the
    choice of the terms the adjustment estimates.

    The differences ``h_GCP - DEM(lon, lat)`` (metres, ellipsoidal heights)
    give an offset, and a tilt east and north (metres per km about the
    centre of ``frame_lonlat``, the points' lon, lat, or of the GCPs) where
    at least TILT_GCPS GCPs span TILT_SPAN of the block along that axis. Their sigma
    combines the scatter of the differences (n - p degrees of freedom) with
    the a-priori ``sigma_dem`` (PRIOR_DOF degrees of freedom). Kept are the
    terms whose fit predicts the GCPs best when each is left out
    (:func:`_loo_terms`): the tilts a few GCPs suggest are mostly their local
    DEM errors, and applying them costs height accuracy (docs/results.md);
    so may an offset where the DEM's error varies more than it. ``applied`` holds the kept terms shrunk by their
    significance, ``c * c^2 / (c^2 + sigma^2)``: a clear offset is kept, one
    within its noise mostly held back.

    Returns None with fewer than MIN_GCPS_DEM_CORRECTION GCPs (with a DEM
    value).
    """
    lon, lat = frame_lonlat if frame_lonlat is not None else (None, None)
    g_lon, g_lat, g_h, g_dem = gcp_dem_heights(problem, dem)
    if g_h.size < MIN_GCPS_DEM_CORRECTION:
        return None
    d = g_h - g_dem
    if lon is None:
        lon0, lat0 = float(np.mean(g_lon)), float(np.mean(g_lat))
        ext_e = ext_n = None
    else:
        lon0, lat0 = float(np.mean(lon)), float(np.mean(lat))
        mx, my = metres_per_degree(lat0)
        ext_e = float(np.ptp(lon)) * mx / 1000.0
        ext_n = float(np.ptp(lat)) * my / 1000.0
    mx, my = metres_per_degree(lat0)
    e = (g_lon - lon0) * mx / 1000.0
    n = (g_lat - lat0) * my / 1000.0
    cols = [np.ones_like(d)]
    which = [0]
    notes = []
    if d.size < TILT_GCPS:
        notes.append(f"no DEM tilt estimated: {d.size} GCPs with a DEM height, "
                     f"{TILT_GCPS} needed")
    else:
        for c, (x, ext) in enumerate(((e, ext_e), (n, ext_n)), start=1):
            if ext is not None and ext > 0 and np.ptp(x) >= TILT_SPAN * ext:
                cols.append(x)
                which.append(c)
            elif ext is not None and ext > 0:
                notes.append(f"no DEM tilt {('east', 'north')[c - 1]} estimated: the GCPs span "
                             f"{100 * np.ptp(x) / ext:.0f} % of the block's extent along it, "
                             f"{100 * TILT_SPAN:.0f} % needed")
    X = np.stack(cols, axis=1)
    coef, s2 = _gcp_fit(X, d, sigma_dem)
    cov = s2 * np.linalg.inv(X.T @ X)
    est = np.full(3, np.nan)
    sig = np.full(3, np.nan)
    est[which] = coef
    sig[which] = np.sqrt(np.diag(cov))
    keep = np.zeros(3, bool)
    keep[which] = _loo_terms(X, d)
    c = np.nan_to_num(est)
    s2c = np.nan_to_num(sig) ** 2
    applied = np.where(keep, c * c ** 2 / np.maximum(c ** 2 + s2c, 1e-300), 0.0)
    after = d - X @ applied[which]
    return DemCorrection(lon0=lon0, lat0=lat0, estimate=est, sigma=sig, applied=applied,
                         n_gcp=int(d.size), residual_rms=float(np.sqrt(np.mean(after ** 2))),
                         notes=tuple(notes))


def missing_correction_note(problem: Problem, dem: Dem) -> str:
    """Why a block with GCPs has no DEM correction (:func:`fit_dem_correction`
    returned None): the count of GCPs with a DEM height against
    MIN_GCPS_DEM_CORRECTION; "" without GCPs (the DEM is then the height
    datum, as the free network's note says)."""
    n_ctl = int(np.sum(problem.role == Role.CONTROL))
    if n_ctl == 0:
        return ""
    n = gcp_dem_heights(problem, dem)[2].size
    return (f"no DEM correction: {n} of the {n_ctl} GCPs with a DEM height, "
            f"{MIN_GCPS_DEM_CORRECTION} needed (the DEM is the height datum)")


def _gcp_fit(X: np.ndarray, d: np.ndarray, sigma_dem: float):
    """Least-squares coefficients of the GCP height differences ``d``
    (metres) on the columns of ``X``, and the variance of one difference
    (square metres): their scatter about the fit (n - p degrees of freedom)
    combined with the a-priori ``sigma_dem`` (PRIOR_DOF degrees of freedom)."""
    coef, *_ = np.linalg.lstsq(X, d, rcond=None)
    res = d - X @ coef
    dof = d.size - X.shape[1]
    return coef, (float(np.sum(res ** 2)) + PRIOR_DOF * sigma_dem ** 2) / (dof + PRIOR_DOF)


def _loo_terms(X: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Which columns of ``X`` (offset first, then tilts) to keep: the subset
    (none; the offset; the offset and any of the tilts) whose least-squares
    fit predicts each GCP's height difference ``d`` (metres) best when that
    GCP is left out. A DEM whose error at the GCPs is their local error, not
    a block-wide offset or tilt, keeps nothing: a correction would carry one
    GCP's error to every point."""
    n, p = X.shape
    subsets = [()] + [(0,) + tuple(t for t in range(1, p) if mask >> (t - 1) & 1)
                      for mask in range(2 ** (p - 1))]
    best, best_sse = (), float(np.sum(d ** 2))
    for cols in subsets[1:]:
        if len(cols) >= n:
            continue
        Xs = X[:, list(cols)]
        H = Xs @ np.linalg.pinv(Xs)
        h = np.clip(np.diag(H), 0.0, 1.0 - 1e-9)
        sse = float(np.sum(((d - H @ d) / (1.0 - h)) ** 2))
        if sse < best_sse:
            best, best_sse = cols, sse
    keep = np.zeros(p, bool)
    keep[list(best)] = True
    return keep


def correction_model(problem: Problem, dem: Dem, state: State):
    """The GCP-only fit (``fit_dem_correction``) and the DEM correction to
    estimate with the adjustment, about the block centre: the terms the fit
    keeps, with zero-mean priors (CORRECTION_PRIOR DEM sigmas for the
    offset, that over the block's half extent for a tilt). (None, None) with
    fewer than MIN_GCPS_DEM_CORRECTION GCPs: without GCPs the DEM is the
    height datum."""
    fit = fit_dem_correction(problem, dem, problem.sigmas.dem, (state.lon, state.lat))
    if fit is None:
        return None, None
    mx, my = metres_per_degree(fit.lat0)
    half_e = max(float(np.ptp(state.lon)) * mx / 2000.0, 1e-3)
    half_n = max(float(np.ptp(state.lat)) * my / 2000.0, 1e-3)
    tau = CORRECTION_PRIOR * problem.sigmas.dem
    terms = tuple(t for t in range(3) if t == 0 or fit.applied[t] != 0.0)
    return fit, DemCorrectionModel(lon0=fit.lon0, lat0=fit.lat0, terms=terms,
                                   prior_sigma=np.array([tau, tau / half_e, tau / half_n]))


#: Points whose heights the rays see (DEM share below one half) needed to
#: measure the correlation of the DEM's error; with fewer it is not measured.
MIN_CORRELATION_POINTS = 12
#: Pairs per distance class of the correlation, at least.
MIN_PAIRS = 20
#: Points whose pairs are used, at most (a seeded sample beyond).
MAX_CORRELATION_POINTS = 2000


def dem_error_correlation_length(state: State, dem: Dem, seen: np.ndarray) -> Optional[float]:
    """The distance (metres) over which the DEM's error at the points stays
    correlated: the smallest distance class whose correlation of the
    differences DEM - h falls below one half, over the points in ``seen``
    (boolean (P,): points whose heights do not come from the DEM, heights in
    metres above the ellipsoid). A DEM whose error stays correlated over
    the whole block (a flat DEM: its error is the relief) gives the block's
    largest distance. None with fewer than MIN_CORRELATION_POINTS points.

    The differences include the rays' own height noise, which lowers the
    correlation at every distance: a DEM whose error is small against it
    gets a short length, and its heights weigh nearly as independent.
    """
    sel = np.nonzero(seen)[0]
    return correlation_length(state.lon[sel], state.lat[sel], state.h[sel], dem)


def correlation_length(lon: np.ndarray, lat: np.ndarray, h: np.ndarray, dem: Dem,
                       centred: bool = False) -> Optional[float]:
    """:func:`dem_error_correlation_length` over the points (lon, lat in
    degrees, h in metres above the ellipsoid, shape (n,) each); with
    ``centred``, of the differences about their median (the DEM's error
    without its offset)."""
    hd = dem.sample(lon, lat)
    ok = np.isfinite(hd)
    lon, lat, v = lon[ok], lat[ok], (hd - h)[ok]
    if v.size < MIN_CORRELATION_POINTS:
        return None
    if centred:
        v = v - np.median(v)
    if v.size > MAX_CORRELATION_POINTS:
        pick = np.sort(np.random.default_rng(0).choice(v.size, MAX_CORRELATION_POINTS,
                                                       replace=False))
        lon, lat, v = lon[pick], lat[pick], v[pick]
    mx, my = metres_per_degree(float(np.mean(lat)))
    x, y = lon * mx, lat * my
    i, j = np.triu_indices(v.size, k=1)
    d = np.hypot(x[i] - x[j], y[i] - y[j])
    c0 = float(np.mean(v * v))
    if c0 <= 0 or not np.any(d > 0):
        return None
    d_max = float(d.max())
    edges = np.geomspace(max(float(np.min(d[d > 0])), 10.0), d_max, 13)
    k = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, edges.size - 2)
    prod = v[i] * v[j]
    n = np.bincount(k, minlength=edges.size - 1)
    rho = np.bincount(k, weights=prod, minlength=edges.size - 1) / np.maximum(n, 1) / c0
    for b in range(edges.size - 1):
        if n[b] >= MIN_PAIRS and rho[b] < 0.5:
            return float(np.sqrt(edges[b] * edges[b + 1]))
    return d_max


@dataclass(frozen=True)
class RaysOffset:
    """The DEM offset from the GCPs and the rays together (metres, height
    minus DEM at the block centre, the GCPs' tilts removed).

    Attributes
    ----------
    gcps, gcps_sigma : float
        The GCPs' declustered mean difference and its sigma.
    rays, rays_sigma : float
        The rays' declustered mean difference and its sigma (their
        vertical datum's included).
    combined, sigma : float
        The minimum-variance combination of the two, and its sigma.
    independent_gcps, independent_rays : float
        Independent locations of the GCPs and of the rays' points at the
        DEM error's correlation length.
    correlation_length : float
        Metres.
    """

    gcps: float
    gcps_sigma: float
    rays: float
    rays_sigma: float
    combined: float
    sigma: float
    independent_gcps: float
    independent_rays: float
    correlation_length: float


#: The rays' height differences to the DEM within this many robust sigmas of
#: their median enter the offset (blunders apart).
RAYS_CLIP = 3.0


def _noted(fit: DemCorrection, note: str) -> DemCorrection:
    """``fit`` with ``note`` added to its notes."""
    return replace(fit, notes=fit.notes + (note,))


def with_rays_offset(fit: DemCorrection, problem: Problem, dem: Dem, rays,
                     block_lonlat=None) -> Tuple[DemCorrection, Optional[RaysOffset]]:
    """The DEM correction's offset from the GCPs and from the heights the
    rays see, together.

    Both see the DEM's error where they are: the block's offset plus a
    local part correlated over the error's correlation length, so points
    closer than it weigh together as one (1 / n each, n the points within
    it): clustered GCPs on a flat DEM see the relief at one place. The GCPs'
    differences scatter by the DEM's error; their own scatter (with the
    sigma given, as in :func:`fit_dem_correction`) measures it where they
    are independent, the rays' (``rays.sigma``) also where they are not, and
    it counts by how far it exceeds the rays' datum sigma. The rays'
    differences (``rays``, a :class:`dem_scatter.DemScatter` with heights
    and a datum sigma, from a fit that leaves the DEM out) scatter by the
    DEM's error and their own noise, and share their vertical datum's error.
    The offset the block needs is the DEM's error averaged over the block's
    own points (``block_lonlat``: lon, lat in degrees of every point, (P,)
    each; default: the rays' and the GCPs' points), not over the terrain at
    large: a sample of them (the GCPs, the rays' points) misses that mean by
    the local error's variance times 1 / n - 1 / N (n its independent
    locations, N the block's), so rays that see heights over the whole block
    measure it up to their own noise and datum.
    The offset is the minimum-variance combination of the two declustered
    means, applied shrunk by its significance as the GCP fit's is
    (``c * c^2 / (c^2 + sigma^2)``); the GCPs' tilts stay as applied.
    ``dem``: the DEM as given (metres above the ellipsoid). ``fit``
    with a note of why (and None) without the rays' heights or datum sigma,
    or with too few rays' points to measure the correlation length.
    """
    if not np.isfinite(fit.estimate[0]):
        return fit, None
    if rays is None or rays.heights is None or rays.datum_sigma is None:
        why = "no heights measured by the rays" if rays is None else \
            "the rays' fit without the DEM failed"
        return _noted(fit, f"the DEM offset from the GCPs alone: {why}"), None
    g_lon, g_lat, g_h, g_dem = gcp_dem_heights(problem, dem)
    lon, lat, h = rays.heights.T
    hd = dem.sample(lon, lat)
    ok = np.isfinite(hd)
    lon, lat, h, hd = lon[ok], lat[ok], h[ok], hd[ok]
    d_r = h - hd
    keep = np.abs(d_r - np.median(d_r)) <= RAYS_CLIP * max(rays.scatter, 1e-9)
    lon, lat, h, d_r = lon[keep], lat[keep], h[keep], d_r[keep]
    length = correlation_length(lon, lat, h, dem, centred=True)
    if length is None:
        n = lon.size
        why = (f"{n} points the rays see heights at (on the DEM, within {RAYS_CLIP:g} sigmas "
               f"of their median), {MIN_CORRELATION_POINTS} needed to measure the DEM error's "
               "correlation length" if n < MIN_CORRELATION_POINTS else
               "their differences to the DEM have no spread or no distance")
        return _noted(fit, f"the DEM offset from the GCPs alone, not the rays: {why}"), None
    tilt = CorrectedDem(dem, fit.lon0, fit.lat0, np.r_[0.0, fit.applied[1:]])
    d_g = g_h - g_dem - tilt.correction(g_lon, g_lat)
    d_r = d_r - tilt.correction(lon, lat)
    w_g = 1.0 / neighbours(g_lon, g_lat, length)
    w_r = 1.0 / neighbours(lon, lat, length)
    n_g, n_r = float(np.sum(w_g)), float(np.sum(w_r))
    b_lon, b_lat = (np.r_[lon, g_lon], np.r_[lat, g_lat]) if block_lonlat is None \
        else block_lonlat
    n_b = max(float(np.sum(1.0 / neighbours(b_lon, b_lat, length))), n_g, n_r)
    _, var_own = _gcp_fit(np.ones((d_g.size, 1)), d_g, problem.sigmas.dem)
    var_e = max(rays.sigma ** 2, 1e-12)
    trust = var_e / (var_e + rays.datum_sigma ** 2)
    v_g = (trust * var_e + (1.0 - trust) * var_own) * (1.0 / n_g - 1.0 / n_b) \
        + problem.sigmas.gcp_height ** 2 / d_g.size
    v_r = var_e * (1.0 / n_r - 1.0 / n_b) + rays.ray_sigma ** 2 / n_r + rays.datum_sigma ** 2
    m_g = float(np.sum(w_g * d_g)) / n_g
    m_r = float(np.sum(w_r * d_r)) / n_r
    var_c = 1.0 / (1.0 / v_g + 1.0 / v_r)
    c = var_c * (m_g / v_g + m_r / v_r)
    est, sig, applied = fit.estimate.copy(), fit.sigma.copy(), fit.applied.copy()
    est[0], sig[0] = c, np.sqrt(var_c)
    applied[0] = c ** 3 / max(c ** 2 + var_c, 1e-300)
    after = g_h - g_dem - CorrectedDem(dem, fit.lon0, fit.lat0, applied).correction(g_lon, g_lat)
    info = RaysOffset(gcps=m_g, gcps_sigma=float(np.sqrt(v_g)), rays=m_r,
                      rays_sigma=float(np.sqrt(v_r)), combined=float(c),
                      sigma=float(np.sqrt(var_c)), independent_gcps=n_g, independent_rays=n_r,
                      correlation_length=float(length))
    return replace(fit, estimate=est, sigma=sig, applied=applied,
                   residual_rms=float(np.sqrt(np.mean(after ** 2)))), info
