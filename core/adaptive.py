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

1. The DEM correction ``c`` (offset, and a tilt where the GCPs span the
   block) from the GCP heights by least squares, each coefficient shrunk by
   its significance (:func:`estimate_dem_correction`).
2. A robust stage that finds blunders: Huber iterations (and, with
   ``robust="l1"``, L1 programs from their result); measurements with
   standardised residuals above the flag threshold are left out.
3. Least squares on the accepted measurements, with sigma_px and sigma_DEM
   estimated from the data by variance component estimation (the settings'
   values are only the start): the image residuals and the DEM residuals of
   the points and of the GCPs give their group's sigma, each weighted
   square divided by its group's redundancy, repeated to a fixed point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from .block import Problem, Role, State
from .dem import CorrectedDem, Dem
from .geodesy import metres_per_degree
from .lsq import (FLAG_K, L1_FLAG_K, HUBER_K, AdjustmentResult, DemCorrection, LsqSettings,
                  PointModel, initial_state, iterate, standardised)

#: A coefficient of the DEM tilt is estimated only when the GCPs span at
#: least this share of the block's extent along its axis (else the tilt is
#: an extrapolation from a cluster).
TILT_SPAN = 0.5
#: Prior degrees of freedom of sigma_DEM in the scatter of the GCP height
#: differences: with few GCPs their scatter alone is no estimate.
PRIOR_DOF = 2.0
#: Prior degrees of freedom of the start values in the variance component
#: estimation: a group's sigma^2 is (omega * sigma^2 + nu * start^2) /
#: (r + nu). A small block (the ZY-3-like nadir block: redundancy 4.5 in 122
#: image observations) cannot estimate its sigmas alone; a large one is not
#: held back by the start values.
VCE_PRIOR_DOF = 10.0
#: Smallest redundancy of the DEM observations (points and GCPs together)
#: for sigma_DEM to be estimated; with less it keeps its start value.
MIN_DEM_REDUNDANCY = 3.0
#: Sigmas are limited to this factor of their start values (either way).
MAX_SIGMA_FACTOR = 20.0


@dataclass(frozen=True)
class AdaptiveSettings:
    """Settings of the adaptive adjustment.

    Attributes
    ----------
    max_iterations, tol_plane, tol_height, tol_bias, precision
        As in :class:`lsq.LsqSettings`, for each least-squares run (metres,
        metres, pixels).
    robust : str
        "huber" (Huber iterations find the blunders), "l1" (then L1 programs
        from the Huber solution) or "none".
    estimate_sigmas : bool
        Estimate sigma_px and sigma_DEM by variance component estimation.
    max_rounds : int
        Rounds of variance component estimation.
    tol_sigma : float
        Relative change of both sigmas below which the estimation stops.
    dem_correction : bool
        Estimate and apply the DEM correction from the GCP heights.
    """

    max_iterations: int = 30
    tol_plane: float = 1e-3
    tol_height: float = 1e-3
    tol_bias: float = 1e-4
    precision: bool = True
    robust: str = "huber"
    estimate_sigmas: bool = True
    max_rounds: int = 10
    tol_sigma: float = 0.01
    dem_correction: bool = True


def estimate_dem_correction(problem: Problem, dem: Dem, sigma_dem: float,
                            frame_lonlat=None) -> Optional[DemCorrection]:
    """DEM correction from the GCP heights by least squares.

    The differences ``h_GCP - DEM(lon, lat)`` (metres, ellipsoidal heights)
    give an offset, and a tilt east and north (metres per km about the block
    centre) where at least 5 GCPs span TILT_SPAN of the block along that
    axis. Their sigma combines the scatter of the differences (n - p degrees
    of freedom) with the a-priori ``sigma_dem`` (PRIOR_DOF degrees of
    freedom). Each coefficient is applied shrunk by its significance,
    ``c * c^2 / (c^2 + sigma_c^2)``: an offset of one sigma is halved, a
    clear one kept, so that a few GCPs on a rough DEM cannot make heights
    worse than no correction.

    Returns None without GCPs (or without DEM values at them).
    """
    ctl = problem.role == Role.CONTROL
    lon, lat = frame_lonlat if frame_lonlat is not None else (None, None)
    if not ctl.any():
        return None
    g_lon, g_lat, g_h = problem.survey[ctl, 0], problem.survey[ctl, 1], problem.survey[ctl, 2]
    d = g_h - dem.sample(g_lon, g_lat)
    ok = np.isfinite(d)
    if not ok.any():
        return None
    g_lon, g_lat, d = g_lon[ok], g_lat[ok], d[ok]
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
    if d.size >= 5:
        for c, (x, ext) in enumerate(((e, ext_e), (n, ext_n)), start=1):
            if ext is not None and ext > 0 and np.ptp(x) >= TILT_SPAN * ext:
                cols.append(x)
                which.append(c)
    X = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(X, d, rcond=None)
    res = d - X @ coef
    dof = d.size - X.shape[1]
    s2 = (float(np.sum(res ** 2)) + PRIOR_DOF * sigma_dem ** 2) / (dof + PRIOR_DOF)
    cov = s2 * np.linalg.inv(X.T @ X)
    est = np.full(3, np.nan)
    sig = np.full(3, np.nan)
    est[which] = coef
    sig[which] = np.sqrt(np.diag(cov))
    applied = np.zeros(3)
    applied[which] = coef * coef ** 2 / (coef ** 2 + sig[which] ** 2)
    after = d - X @ applied[which]
    return DemCorrection(lon0=lon0, lat0=lat0, estimate=est, sigma=sig, applied=applied,
                         n_gcp=int(d.size), residual_rms=float(np.sqrt(np.mean(after ** 2))))


def _gcp_dem_residuals(problem, dem):
    """Surveyed GCP height minus (corrected) DEM height (metres)."""
    ctl = problem.role == Role.CONTROL
    d = problem.survey[ctl, 2] - dem.sample(problem.survey[ctl, 0], problem.survey[ctl, 1])
    return d[np.isfinite(d)]


def _with_sigmas(problem: Problem, f_img: float, sigma_dem: float) -> Problem:
    s = problem.sigmas
    return replace(problem, sigmas=replace(s, image_tp=s.image_tp * f_img,
                                           image_gcp=s.image_gcp * f_img, dem=sigma_dem))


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
        correction, also in ``state.dem_bias`` (as applied).
    """
    t0 = time.perf_counter()
    if state is None:
        state, _ = initial_state(problem, dem)
    warnings = []
    corr = None
    work_dem = dem
    if settings.dem_correction:
        corr = estimate_dem_correction(problem, dem, problem.sigmas.dem,
                                       (state.lon, state.lat))
        if corr is not None and np.any(corr.applied != 0):
            work_dem = CorrectedDem(dem, corr.lon0, corr.lat0, corr.applied)
    models = np.full(problem.n_points, PointModel.DEM_WEIGHTED)
    excl = np.zeros(problem.n_obs, bool) if exclude is None else exclude.copy()

    def stage(prob, huber_k, st, ex, precision, frac0, frac1):
        ls = LsqSettings(max_iterations=settings.max_iterations, tol_plane=settings.tol_plane,
                         tol_height=settings.tol_height, tol_bias=settings.tol_bias,
                         huber_k=huber_k, precision=precision)
        cb = None
        if progress is not None:
            def cb(f):
                return progress(frac0 + (frac1 - frac0) * f)
        return iterate(prob, work_dem, models, ls, st, "adaptive", cb, ex)

    timings = {}
    history = []
    robust_flags = np.zeros(problem.n_obs, bool)
    if settings.robust in ("huber", "l1"):
        rob = stage(problem, HUBER_K, state, excl, False, 0.0, 0.3)
        history += [dict(h, stage="huber") for h in rob.history]
        state = rob.state
        robust_flags = rob.std_residual > FLAG_K
        if settings.robust == "l1":
            from .l1 import L1Settings, l1_refinement
            l1 = l1_refinement(problem, work_dem, state, L1Settings(
                polish=False, precision=False, estimate_dem_bias=False),
                progress=None if progress is None else (lambda f: progress(0.3 + 0.3 * f)),
                exclude=excl)
            state = l1.state.copy()
            state.dem_bias = np.zeros(3)
            robust_flags = standardised(problem, l1.residuals)[0] > L1_FLAG_K
            warnings.extend(l1.warnings)
        robust_flags &= ~excl
        timings["robust_s"] = time.perf_counter() - t0
    elif settings.robust != "none":
        raise ValueError(f"robust must be 'huber', 'l1' or 'none', not {settings.robust!r}")
    excl = excl | robust_flags
    # Least squares on the accepted measurements, with the variance
    # components re-estimated between runs (each run starts from the last).
    f_img, s_dem = 1.0, problem.sigmas.dem
    rounds = 0
    dem_fixed = False
    t_ls = time.perf_counter()
    for rounds in range(1, (settings.max_rounds if settings.estimate_sigmas else 1) + 1):
        prob = _with_sigmas(problem, f_img, s_dem)
        res = stage(prob, None, state, excl, False, 0.6, 0.95)
        history += [dict(h, stage=f"least squares {rounds}") for h in res.history]
        state = res.state
        if not settings.estimate_sigmas:
            break
        c = res.components
        g = _gcp_dem_residuals(problem, work_dem)
        n_par = 0.0
        if corr is not None:
            n_par = float(np.sum(np.where(np.isfinite(corr.estimate),
                                          corr.applied / np.where(corr.estimate != 0,
                                                                  corr.estimate, 1.0), 0.0)))
        r_dem = c.r_dem + max(g.size - n_par, 0.0)
        nu = VCE_PRIOR_DOF
        f_new = np.sqrt((c.omega_img * f_img ** 2 + nu) / (max(c.r_img, 0.0) + nu))
        f_new = float(np.clip(f_new, 1 / MAX_SIGMA_FACTOR, MAX_SIGMA_FACTOR))
        if r_dem >= MIN_DEM_REDUNDANCY:
            omega = c.omega_dem + float(np.sum((g / s_dem) ** 2))
            s_new = np.sqrt((omega * s_dem ** 2 + nu * problem.sigmas.dem ** 2) / (r_dem + nu))
            s_new = float(np.clip(s_new, problem.sigmas.dem / MAX_SIGMA_FACTOR,
                                  problem.sigmas.dem * MAX_SIGMA_FACTOR))
        else:
            s_new, dem_fixed = s_dem, True
        done = abs(f_new / f_img - 1) < settings.tol_sigma and abs(s_new / s_dem - 1) < \
            settings.tol_sigma
        f_img, s_dem = f_new, s_new
        if done:
            break
    prob = _with_sigmas(problem, f_img, s_dem)
    final = stage(prob, None, state, excl, settings.precision, 0.95, 1.0)
    timings.update(final.timings)
    timings["least_squares_s"] = time.perf_counter() - t_ls
    timings["iterations_s"] = time.perf_counter() - t0
    if settings.estimate_sigmas:
        if dem_fixed:
            warnings.append(
                f"sigma_DEM kept at its start value {s_dem:.2f} m: the block's rays hardly "
                "see heights and too few GCPs measure the DEM error.")
        if rounds == settings.max_rounds:
            warnings.append(f"Variance components not settled after {rounds} rounds.")
    state = final.state.copy()
    if corr is not None:
        state.dem_bias = corr.applied.copy()
    n_robust = int(robust_flags.sum())
    reason = final.reason
    if settings.estimate_sigmas:
        reason += (f"; variance components after {rounds} round(s): sigma_px "
                   f"{prob.sigmas.image_tp:.3f} px, sigma_DEM {s_dem:.2f} m")
    if n_robust:
        reason += f"; {n_robust} measurement(s) left out by the robust stage"
    history += [dict(h, stage="final") for h in final.history]
    return replace(final, state=state, reason=reason, warnings=tuple(warnings) + final.warnings,
                   timings=timings, history=tuple(history), iterations=len(history),
                   sigma_px=float(prob.sigmas.image_tp) if settings.estimate_sigmas else None,
                   sigma_dem=float(s_dem) if settings.estimate_sigmas else None,
                   dem_correction=corr)
