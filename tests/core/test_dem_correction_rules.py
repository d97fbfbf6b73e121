"""The DEM correction's rules, each against a value written out from its
definition on a scripted block (no images, no adjustment): the GCP-only fit
solved from its normal equations, the leave-one-out choice of its terms by
refitting without each GCP, the kernel's normal equations of the correction
from a dense Jacobian, the redundancy traces and the summary by hand, the
declustering and the DEM error's correlation length by loops over the
points and their pairs. Heights in metres above the WGS84 ellipsoid, lon,
lat in degrees, the correction's tilts in metres per km. A second or so."""

from dataclasses import FrozenInstanceError, replace
from types import SimpleNamespace

import numpy as np
import pytest
import rpcblock.core.adjust.dem_correction as dc
from rpcblock.core.data.block import Problem, Role, State

# WGS84, for the east / north kilometres written out.
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
LON0, LAT0 = 10.0, 40.0


def _km(lon, lat, lon0, lat0):
    """East and north (km) of lon, lat about lon0, lat0 on the tangent
    scales of the WGS84 ellipsoid at lat0 (radii of curvature)."""
    phi = np.radians(lat0)
    w = np.sqrt(1 - E2 * np.sin(phi) ** 2)
    east = np.radians(np.asarray(lon) - lon0) * A / w * np.cos(phi) / 1000.0
    north = np.radians(np.asarray(lat) - lat0) * A * (1 - E2) / w ** 3 / 1000.0
    return east, north


class PlaneDem:
    """A DEM of 300 m + 0.01 m per (lon, lat) unit pattern, NaN east of
    ``nodata_east`` (degrees)."""

    def __init__(self, nodata_east=np.inf):
        self.nodata_east = nodata_east

    def sample(self, lon, lat):
        lon, lat = np.asarray(lon, float), np.asarray(lat, float)
        h = 300.0 + 40.0 * np.sin(30 * (lon - LON0)) + 25.0 * np.cos(40 * (lat - LAT0))
        return np.where(lon > self.nodata_east, np.nan, h)


def _problem(gcp_lon, gcp_lat, gcp_h, n_other=20, seed=1, reference=None):
    """A problem without images: the GCPs given, then ``n_other`` tie and
    check points scattered over a block of about 12 x 9 km."""
    rng = np.random.default_rng(seed)
    g = len(gcp_lon)
    lon = np.concatenate([gcp_lon, LON0 + rng.uniform(-0.07, 0.07, n_other)])
    lat = np.concatenate([gcp_lat, LAT0 + rng.uniform(-0.04, 0.04, n_other)])
    P = lon.size
    role = np.full(P, Role.TIE)
    role[:g] = Role.CONTROL
    role[g:g + 5] = Role.CHECK
    survey = np.full((P, 3), np.nan)
    survey[:g] = np.stack([gcp_lon, gcp_lat, gcp_h], axis=1)
    survey[g:g + 5, :2] = np.stack([lon[g:g + 5], lat[g:g + 5]], axis=1)
    survey[g:g + 5, 2] = 500.0
    e = np.zeros(0, int)
    problem = Problem(image_ids=[], rpcs=[], point_ids=np.array([f"p{k}" for k in range(P)]),
                      role=role, survey=survey, obs_point=e, obs_image=e, sample=np.zeros(0),
                      line=np.zeros(0), obs_row=e, reference=reference)
    state = State(bias=np.zeros((0, 6)), lon=lon, lat=lat, h=rng.normal(300, 30, P))
    return problem, state


def _gcps(n, spread_east=0.06, spread_north=0.002, seed=2, offset=3.0, tilt=(0.4, 0.0),
          noise=0.5):
    """n GCPs over ``spread_east`` x ``spread_north`` degrees about the
    block centre, with surveyed heights DEM + offset + tilt (m per km) +
    noise (metres)."""
    rng = np.random.default_rng(seed)
    lon = LON0 + np.linspace(-spread_east, spread_east, n)
    lat = LAT0 + rng.uniform(-spread_north, spread_north, n)
    e, nn = _km(lon, lat, LON0, LAT0)
    h = PlaneDem().sample(lon, lat) + offset + tilt[0] * e + tilt[1] * nn + rng.normal(0, noise, n)
    return lon, lat, h


def _loo_sse(X, d, cols):
    """Sum of the squared errors of predicting each d[i] from the
    least-squares fit of columns ``cols`` without row i."""
    sse = 0.0
    for i in range(d.size):
        keep = np.arange(d.size) != i
        if cols:
            Xs = X[np.ix_(keep, list(cols))]
            coef = np.linalg.solve(Xs.T @ Xs, Xs.T @ d[keep])
            pred = X[i, list(cols)] @ coef
        else:
            pred = 0.0
        sse += (d[i] - pred) ** 2
    return sse


def _best_subset(X, d):
    """The subset (none; the offset; the offset with any tilts) with the
    smallest leave-one-out error, fitted only with fewer columns than rows."""
    n, p = X.shape
    cands = [()] + [(0,) + extra for extra in ([()] + [(t,) for t in range(1, p)]
                                               + ([tuple(range(1, p))] if p > 2 else []))]
    best, best_sse = (), _loo_sse(X, d, ())
    for cols in dict.fromkeys(cands):
        if cols and len(cols) < n:
            sse = _loo_sse(X, d, cols)
            if sse < best_sse:
                best, best_sse = cols, sse
    return best


def test_the_limits_are_those_documented():
    assert (dc.TILT_SPAN, dc.PRIOR_DOF, dc.MIN_GCPS_DEM_CORRECTION) == (0.5, 2.0, 3)
    assert dc.CORRECTION_PRIOR == 2.0
    assert (dc.MIN_CORRELATION_POINTS, dc.MIN_PAIRS, dc.MAX_CORRELATION_POINTS) == (12, 20, 2000)
    assert [(m.name, m.value) for m in dc.DemCorrectionMode] == [
        ("GCPS", "gcps"), ("JOINT", "joint"), ("NONE", "none")]
    fit = dc.DemCorrection(0.0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), 3, 0.0)
    with pytest.raises(FrozenInstanceError):
        fit.n_gcp = 4
    with pytest.raises(FrozenInstanceError):
        dc.DemCorrectionModel(0.0, 0.0, (0,), np.ones(3)).terms = (0, 1)


@pytest.mark.parametrize("case", ["tilt_east", "tilt_both", "offset_only", "noise", "no_frame"])
def test_the_gcp_fit_is_least_squares_with_the_left_out_choice_of_terms(case):
    """Estimate, sigma (scatter with PRIOR_DOF degrees of the a-priori
    sigma), the terms kept by leave-one-out and their shrunk values, from
    the normal equations of the differences GCP minus DEM."""
    sigma_dem = 4.0
    kw = {"tilt_east": {}, "tilt_both": {"spread_north": 0.04, "tilt": (0.4, -0.6)},
          "offset_only": {"tilt": (0.0, 0.0)},
          "noise": {"offset": 0.0, "tilt": (0.0, 0.0), "noise": 2.0},
          "no_frame": {}}[case]
    glon, glat, gh = _gcps(9, **kw)
    problem, state = _problem(glon, glat, gh)
    frame = None if case == "no_frame" else (state.lon, state.lat)
    fit = dc.fit_dem_correction(problem, PlaneDem(), sigma_dem, frame)
    d = gh - PlaneDem().sample(glon, glat)
    if frame is None:
        lon0, lat0 = glon.mean(), glat.mean()
    else:
        lon0, lat0 = state.lon.mean(), state.lat.mean()
    e, n = _km(glon, glat, lon0, lat0)
    cols, which = [np.ones(9)], [0]
    if frame is not None:
        ext_e, ext_n = _km(np.array([state.lon.min(), state.lon.max()]),
                           np.array([state.lat.min(), state.lat.max()]), lon0, lat0)
        for c, x, ext in ((1, e, ext_e), (2, n, ext_n)):
            if np.ptp(x) >= 0.5 * np.ptp(ext):
                cols.append(x)
                which.append(c)
    # The GCPs span the block east-west; north-south in one case only.
    assert which == {"no_frame": [0], "tilt_both": [0, 1, 2]}.get(case, [0, 1])
    X = np.stack(cols, axis=1)
    coef = np.linalg.solve(X.T @ X, X.T @ d)
    res = d - X @ coef
    s2 = (res @ res + 2.0 * sigma_dem ** 2) / (9 - X.shape[1] + 2.0)
    sig = np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X)))
    kept = _best_subset(X, d)
    applied = np.zeros(3)
    for k, c in enumerate(which):
        if k in kept:
            applied[c] = coef[k] ** 3 / (coef[k] ** 2 + sig[k] ** 2)
    assert (fit.lon0, fit.lat0) == pytest.approx((lon0, lat0), abs=1e-12)
    assert fit.n_gcp == 9
    assert np.allclose(fit.estimate[which], coef, rtol=1e-9, atol=1e-9)
    assert np.allclose(fit.sigma[which], sig, rtol=1e-9)
    unused = [c for c in range(3) if c not in which]
    assert np.all(np.isnan(fit.estimate[unused])) and np.all(np.isnan(fit.sigma[unused]))
    assert np.allclose(fit.applied, applied, rtol=1e-9, atol=1e-12)
    after = d - X @ applied[which]
    assert fit.residual_rms == pytest.approx(np.sqrt(np.mean(after ** 2)), rel=1e-9)
    expect_kept = {"tilt_east": (0, 1), "tilt_both": (0, 1, 2), "offset_only": (0,),
                   "noise": (), "no_frame": (0,)}[case]
    assert kept == expect_kept


def test_tilts_need_five_gcps_and_half_the_extent():
    """Four GCPs spread over the block, or five spread north-south only
    over less than TILT_SPAN of its extent east-west: the offset alone."""
    glon, glat, gh = _gcps(4)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert np.isfinite(fit.estimate[0]) and np.all(np.isnan(fit.estimate[1:]))
    glon, glat, gh = _gcps(5)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert np.isfinite(fit.estimate[1]) and np.isnan(fit.estimate[2])
    # The east-west spread just below and above half the extent.
    ext = np.ptp(state.lon)
    for share, tilted in ((0.49, False), (0.51, True)):
        lon = np.linspace(LON0 - share * ext / 2, LON0 + share * ext / 2, 6)
        lat = np.full(6, LAT0) + np.arange(6) * 1e-4
        p2, s2 = _problem(lon, lat, PlaneDem().sample(lon, lat) + 1.0)
        s2 = replace(s2, lon=np.concatenate([lon, state.lon[6:]]),
                     lat=np.concatenate([lat, state.lat[6:]]))
        s2.lon[-2:] = [state.lon.min(), state.lon.max()]
        fit = dc.fit_dem_correction(p2, PlaneDem(), 4.0, (s2.lon, s2.lat))
        assert np.isfinite(fit.estimate[1]) == tilted, share


def test_tilts_of_a_narrow_block_and_of_a_block_without_extent():
    """A block 600 m wide still gets its tilt when the GCPs span it; a
    block of no east-west extent (every point on one meridian) gets none."""
    lon = LON0 + np.linspace(-0.0035, 0.0035, 6)
    lat = LAT0 + np.array([0.003, -0.003, 0.001, -0.001, 0.002, -0.002])
    e, n = _km(lon, lat, LON0, LAT0)
    h = PlaneDem().sample(lon, lat) + 2.0 + 3.0 * e
    problem, state = _problem(lon, lat, h, n_other=0)
    assert np.ptp(_km(state.lon, state.lat, LON0, LAT0)[0]) < 1.0
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert np.isfinite(fit.estimate[1]) and fit.estimate[1] == pytest.approx(3.0, abs=1e-6)
    meridian = np.full(6, LON0)
    problem, state = _problem(meridian, lat, PlaneDem().sample(meridian, lat) + 2.0, n_other=0)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert np.isnan(fit.estimate[1]) and np.isfinite(fit.estimate[2])


def test_gcps_without_a_dem_height_or_from_the_dem_are_left_out():
    """A GCP on the DEM's nodata and a reference GCP (its height read from
    the DEM) say nothing of the DEM's error; with fewer than three left
    there is no correction."""
    glon, glat, gh = _gcps(5, offset=2.0, tilt=(0.0, 0.0), noise=0.0)
    ref = np.zeros(25, bool)
    ref[1] = True
    problem, state = _problem(glon, glat, gh, reference=ref)
    dem = PlaneDem(nodata_east=glon[3] + 1e-6)
    lon, lat, hs, hd = dc.gcp_dem_heights(problem, dem)
    assert np.array_equal(lon, glon[[0, 2, 3]]) and np.array_equal(hs, gh[[0, 2, 3]])
    assert np.allclose(hd, PlaneDem().sample(glon[[0, 2, 3]], glat[[0, 2, 3]]))
    fit = dc.fit_dem_correction(problem, dem, 4.0, (state.lon, state.lat))
    assert fit.n_gcp == 3 and fit.estimate[0] == pytest.approx(2.0, abs=1e-9)
    assert dc.fit_dem_correction(problem, PlaneDem(nodata_east=glon[2] + 1e-6), 4.0) is None
    fit_none, model_none = dc.correction_model(
        problem, PlaneDem(nodata_east=glon[2] + 1e-6), state)
    assert fit_none is None and model_none is None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_left_out_terms_equal_refits_without_each_gcp(seed):
    """The kept subset is the one whose fits without each GCP predict it
    best (against keeping nothing), refitted by brute force here."""
    rng = np.random.default_rng(seed)
    n = 6 + seed
    X = np.stack([np.ones(n), rng.uniform(-5, 5, n), rng.uniform(-4, 4, n)], axis=1)
    truth = [np.array([3.0, 0.5, 0.0]), np.array([0.0, 0.0, 0.0]),
             np.array([1.0, 0.0, -0.8]), np.array([2.0, 0.3, 0.3])][seed]
    d = X @ truth + rng.normal(0, 1.0, n)
    keep = dc._loo_terms(X, d)
    want = np.zeros(3, bool)
    want[list(_best_subset(X, d))] = True
    assert np.array_equal(keep, want)
    # Two columns only (an offset and one tilt).
    keep2 = dc._loo_terms(X[:, :2], d)
    want2 = np.zeros(2, bool)
    want2[list(_best_subset(X[:, :2], d))] = True
    assert np.array_equal(keep2, want2)


def test_left_out_terms_skip_subsets_as_large_as_the_gcps():
    """With two GCPs a tilt would pass through both: only the offset is
    tried. With the tilts' columns tried, this d (an exact line) would keep
    them."""
    X = np.array([[1.0, -1.0, 0.5], [1.0, 1.0, -0.5]])
    d = np.array([9.0, 11.0])
    keep = dc._loo_terms(X, d)
    # The offset alone: each GCP predicted by the other, errors 2 and 2,
    # against 9^2 + 11^2 for nothing.
    assert keep.tolist() == [True, False, False]
    X3 = np.array([[1.0, -1.0, 0.5], [1.0, 0.0, 0.1], [1.0, 1.0, -0.4]])
    d3 = np.array([9.0, 10.0, 11.0])
    assert dc._loo_terms(X3, d3).tolist() == [True, True, False]


def test_the_design_and_the_corrected_dem_follow_the_terms():
    corr = dc.DemCorrectionModel(lon0=LON0, lat0=LAT0, terms=(0, 2), prior_sigma=np.ones(3))
    lon = LON0 + np.array([-0.03, 0.0, 0.05])
    lat = LAT0 + np.array([0.02, -0.01, 0.0])
    e, n = _km(lon, lat, LON0, LAT0)
    assert np.allclose(corr.design(lon, lat), np.stack([np.ones(3), n], axis=1), rtol=1e-12)
    full = replace(corr, terms=(0, 1, 2))
    assert np.allclose(full.design(lon, lat), np.stack([np.ones(3), e, n], axis=1), rtol=1e-12)
    c = np.array([1.5, -0.2, 0.7])
    got = corr.corrected(PlaneDem(), c).sample(lon, lat)
    assert np.allclose(got, PlaneDem().sample(lon, lat) + c[0] + c[1] * e + c[2] * n, rtol=1e-12)


@pytest.mark.parametrize("terms", [(0,), (0, 1), (0, 1, 2)])
def test_the_correction_normals_are_those_of_the_dense_jacobian(terms):
    """Points' DEM observations (residual DEM minus h, partials -1 by the
    height and the design by the terms), the GCPs' surveyed heights against
    the corrected DEM and the zero-mean priors, summed as J^T W J and
    -J^T W r from a dense Jacobian."""
    glon, glat, gh = _gcps(6)
    problem, state = _problem(glon, glat, gh)
    rng = np.random.default_rng(7)
    P = problem.n_points
    state = replace(state, dem_bias=np.array([1.2, 0.3, -0.25]))
    corr = dc.DemCorrectionModel(lon0=LON0 + 0.01, lat0=LAT0 - 0.005, terms=terms,
                                 prior_sigma=np.array([8.0, 1.5, 2.5]))
    v = rng.normal(0, 3, P)
    ok = rng.random(P) > 0.3
    sigma_dem = 3.0
    Npg, Ngg, bg = dc.correction_normals(problem, PlaneDem(), state, corr, v, ok, sigma_dem)
    g = len(terms)
    e, n = _km(state.lon, state.lat, corr.lon0, corr.lat0)
    phi = np.stack([np.ones(P), e, n], axis=1)[:, list(terms)]
    ge, gn = _km(glon, glat, corr.lon0, corr.lat0)
    phig = np.stack([np.ones(6), ge, gn], axis=1)[:, list(terms)]
    rows, res, wts = [], [], []
    for p in np.nonzero(ok)[0]:
        j = np.zeros(P + g)
        j[p] = -1.0
        j[P:] = phi[p]
        rows.append(j), res.append(v[p]), wts.append(1 / sigma_dem ** 2)
    c = state.dem_bias[list(terms)]
    hd = PlaneDem().sample(glon, glat)
    for k in range(6):
        j = np.zeros(P + g)
        j[P:] = phig[k]
        rows.append(j), res.append(hd[k] + phig[k] @ c - gh[k]), wts.append(1 / sigma_dem ** 2)
    for t in range(g):
        j = np.zeros(P + g)
        j[P + t] = 1.0
        rows.append(j), res.append(c[t]), wts.append(1 / corr.prior_sigma[terms[t]] ** 2)
    J, r, W = np.array(rows), np.array(res), np.diag(wts)
    N = J.T @ W @ J
    b = -J.T @ W @ r
    assert Npg.shape == (P, 3, g)
    assert np.all(Npg[:, :2, :] == 0)
    assert np.allclose(Npg[:, 2, :], N[:P, P:], rtol=1e-12, atol=1e-15)
    assert np.allclose(Ngg, N[P:, P:], rtol=1e-12)
    assert np.allclose(bg, b[P:], rtol=1e-12)


def _scripted_sol(P, g, seed=3):
    rng = np.random.default_rng(seed)
    L = rng.normal(0, 1, (g, g))
    Q = L @ L.T + g * np.eye(g)
    M = rng.normal(0, 0.3, (P, 3, 3))
    Npp_inv = np.einsum("pij,pkj->pik", M, M) + 0.05 * np.eye(3)
    return SimpleNamespace(d_global=np.zeros(g), global_cofactor=Q * 0.01, Npp_inv=Npp_inv)


def test_the_correction_terms_of_the_variance_components_by_hand():
    """The GCP differences to the corrected DEM; the correction's share of
    the DEM group's redundancy point by point, w (1 - s)^2 phi' Q phi with
    s = w q_hh its own leverage, and at the GCPs w phi' Q phi."""
    glon, glat, gh = _gcps(6)
    problem, state = _problem(glon, glat, gh)
    problem = replace(problem, sigmas=replace(problem.sigmas, dem=3.0))
    state = replace(state, dem_bias=np.array([0.8, -0.1, 0.2]))
    corr = dc.DemCorrectionModel(lon0=LON0, lat0=LAT0, terms=(0, 1),
                                 prior_sigma=np.ones(3))
    P = problem.n_points
    sol = _scripted_sol(P, 2)
    weighted = np.arange(P) % 3 != 0
    d, t_points, t_gcp = dc.correction_terms(problem, PlaneDem(), state, corr, weighted, sol)
    w = 1 / 9.0
    e, n = _km(state.lon, state.lat, LON0, LAT0)
    ge, _ = _km(glon, glat, LON0, LAT0)
    hd = PlaneDem().sample(glon, glat)
    assert np.allclose(d, gh - (hd + 0.8 - 0.1 * ge), rtol=1e-12)
    want = 0.0
    for p in np.nonzero(weighted)[0]:
        f = np.array([1.0, e[p]])
        s = w * sol.Npp_inv[p, 2, 2]
        want += w * (1 - s) ** 2 * f @ sol.global_cofactor @ f
    assert t_points == pytest.approx(want, rel=1e-12)
    want_g = sum(w * np.array([1.0, x]) @ sol.global_cofactor @ np.array([1.0, x]) for x in ge)
    assert t_gcp == pytest.approx(want_g, rel=1e-12)
    assert dc.correction_terms(problem, PlaneDem(), state, None, weighted, sol) is None
    empty = SimpleNamespace(**{**vars(sol), "d_global": np.zeros(0)})
    assert dc.correction_terms(problem, PlaneDem(), state, corr, weighted, empty) is None


def test_the_correction_result_at_the_solution_by_hand():
    glon, glat, gh = _gcps(6)
    problem, state = _problem(glon, glat, gh)
    state = replace(state, dem_bias=np.array([0.8, 0.0, 0.2]))
    corr = dc.DemCorrectionModel(lon0=LON0, lat0=LAT0, terms=(0, 2), prior_sigma=np.ones(3))
    sol = _scripted_sol(problem.n_points, 2)
    out = corr.summary(problem, PlaneDem(), state, sol, 1.7)
    assert (out.lon0, out.lat0, out.n_gcp) == (LON0, LAT0, 6)
    assert out.estimate.shape == out.sigma.shape == out.applied.shape == (3,)
    assert out.estimate[0] == 0.8 and np.isnan(out.estimate[1]) and out.estimate[2] == 0.2
    q = np.diag(sol.global_cofactor)
    assert np.allclose(out.sigma[[0, 2]], 1.7 * np.sqrt(q), rtol=1e-12)
    assert np.isnan(out.sigma[1])
    assert out.applied.tolist() == [0.8, 0.0, 0.2]
    _, gn = _km(glon, glat, LON0, LAT0)
    after = gh - (PlaneDem().sample(glon, glat) + 0.8 + 0.2 * gn)
    assert out.residual_rms == pytest.approx(np.sqrt(np.mean(after ** 2)), rel=1e-12)
    none = corr.summary(problem, PlaneDem(nodata_east=LON0 - 1.0), state, sol, 1.7)
    assert none.n_gcp == 0 and np.isnan(none.residual_rms)


def test_the_correction_model_takes_the_kept_terms_with_their_priors():
    """The offset always, a tilt where the GCP fit applies one; priors
    CORRECTION_PRIOR DEM sigmas, over the block's half extent (km, at least
    1 m) for a tilt."""
    glon, glat, gh = _gcps(9)
    problem, state = _problem(glon, glat, gh)
    problem = replace(problem, sigmas=replace(problem.sigmas, dem=3.0))
    fit, model = dc.correction_model(problem, PlaneDem(), state)
    assert fit.applied[1] != 0 and fit.applied[2] == 0
    assert model.terms == (0, 1)
    assert (model.lon0, model.lat0) == (fit.lon0, fit.lat0)
    ext_e, ext_n = _km(np.array([state.lon.min(), state.lon.max()]),
                       np.array([state.lat.min(), state.lat.max()]), fit.lon0, fit.lat0)
    half_e, half_n = np.ptp(ext_e) / 2, np.ptp(ext_n) / 2
    assert np.allclose(model.prior_sigma, [6.0, 6.0 / half_e, 6.0 / half_n], rtol=1e-9)
    # A noisy offset the fit does not apply is still estimated jointly.
    glon, glat, gh = _gcps(9, offset=0.0, tilt=(0.0, 0.0), noise=2.0)
    problem, state = _problem(glon, glat, gh)
    fit, model = dc.correction_model(problem, PlaneDem(), state)
    assert fit.applied[0] == 0 and model.terms == (0,)
    # Every point on one meridian: the east half extent floors at 1 m.
    flat = replace(state, lon=np.full(state.lon.size, LON0))
    _, model = dc.correction_model(problem, PlaneDem(), flat)
    assert model.prior_sigma[1] == pytest.approx(2.0 * problem.sigmas.dem / 1e-3)
    parallel = replace(state, lat=np.full(state.lat.size, LAT0))
    _, model = dc.correction_model(problem, PlaneDem(), parallel)
    assert model.prior_sigma[2] == pytest.approx(2.0 * problem.sigmas.dem / 1e-3)


def test_declustering_counts_the_points_within_the_radius():
    rng = np.random.default_rng(4)
    P = 60
    lon = LON0 + rng.uniform(-0.02, 0.02, P)
    lat = LAT0 + rng.uniform(-0.015, 0.015, P)
    state = State(bias=np.zeros((0, 6)), lon=lon, lat=lat, h=np.zeros(P))
    points = rng.random(P) > 0.25
    radius = 600.0
    got = dc.dem_declustering(state, points, radius)
    sel = np.nonzero(points)[0]
    e, n = _km(lon, lat, 0.0, lat[sel].mean())
    want = np.ones(P)
    margin = np.inf
    for p in sel:
        dist = np.hypot(e[sel] - e[p], n[sel] - n[p]) * 1000.0
        want[p] = 1.0 / np.sum(dist <= radius)
        margin = min(margin, np.min(np.abs(dist - radius)))
    assert margin > 1e-3   # no pair on the radius, where rounding would decide
    assert np.array_equal(got, want)
    assert np.any(want < 0.5) and np.any((want < 1) & points)
    # No radius, or one point: no declustering, even of points at one place.
    twin = State(bias=np.zeros((0, 6)), lon=np.r_[lon[:5], lon[:5]], lat=np.r_[lat[:5], lat[:5]],
                 h=np.zeros(10))
    for r in (0.0, -1.0):
        assert np.array_equal(dc.dem_declustering(twin, np.ones(10, bool), r), np.ones(10))
    one = np.zeros(P, bool)
    one[3] = True
    assert np.array_equal(dc.dem_declustering(state, one, radius), np.ones(P))
    # Two points half a metre apart share their weight within a radius of
    # one metre.
    dlon = 0.5 / (1000.0 * (_km(LON0 + 1.0, LAT0, LON0, LAT0)[0]))
    pair = State(bias=np.zeros((0, 6)), lon=np.array([LON0, LON0 + dlon, LON0 + 0.1]),
                 lat=np.full(3, LAT0), h=np.zeros(3))
    both = np.array([True, True, False])
    assert dc.dem_declustering(pair, both, 1.0).tolist() == [0.5, 0.5, 1.0]


def _correlation_length(lon, lat, v):
    """The definition written out: pairs in 12 distance classes between the
    shortest (at least 10 m) and the longest pair distance, geometrically
    spaced; the first class with 20 pairs or more whose mean product of the
    differences is below half their mean square gives the geometric mean of
    its bounds; else the longest distance."""
    e, n = _km(lon, lat, 0.0, lat.mean())
    x, y = e * 1000.0, n * 1000.0
    pairs = [(i, j) for i in range(v.size) for j in range(i + 1, v.size)]
    d = np.array([np.hypot(x[i] - x[j], y[i] - y[j]) for i, j in pairs])
    edges = np.geomspace(max(d[d > 0].min(), 10.0), d.max(), 13)
    c0 = np.mean(v * v)
    sums, counts = np.zeros(12), np.zeros(12)
    for (i, j), dist in zip(pairs, d):
        b = 0
        while b < 11 and dist >= edges[b + 1]:
            b += 1
        sums[b] += v[i] * v[j]
        counts[b] += 1
    for b in range(12):
        if counts[b] >= 20 and sums[b] / counts[b] / c0 < 0.5:
            return np.sqrt(edges[b] * edges[b + 1])
    return d.max()


@pytest.mark.parametrize("scale", [800.0, 3000.0, None])
def test_the_correlation_length_by_pairs_and_classes(scale):
    """Differences DEM minus h correlated over ``scale`` metres (None:
    white noise), points a DEM without values drops left out."""
    rng = np.random.default_rng(5)
    P = 90
    lon = LON0 + rng.uniform(-0.06, 0.06, P)
    lat = LAT0 + rng.uniform(-0.04, 0.04, P)
    # Two points 3 m from others: the shortest pair below the classes'
    # lower bound of 10 m.
    lon[1], lat[1] = lon[0] + 3e-5, lat[0]
    lon[3], lat[3] = lon[2], lat[2] + 2e-5
    e, n = _km(lon, lat, LON0, LAT0)
    if scale is None:
        v = rng.normal(0, 3, P)
    else:
        k = 1000.0 / scale
        v = 3 * np.sin(k * e + 0.3) * np.cos(k * n - 0.2) + rng.normal(0, 0.3, P)
    dem = PlaneDem(nodata_east=lon[np.argsort(lon)][-4] - 1e-9)
    h = PlaneDem().sample(lon, lat) - v
    state = State(bias=np.zeros((0, 6)), lon=lon, lat=lat, h=h)
    seen = np.arange(P) % 7 != 0
    got = dc.dem_error_correlation_length(state, dem, seen)
    use = seen & np.isfinite(dem.sample(lon, lat))
    assert use.sum() < seen.sum()
    want = _correlation_length(lon[use], lat[use], v[use])
    assert got == pytest.approx(want, rel=1e-9)


def test_the_correlation_length_of_a_flat_error_is_the_block_and_too_few_points_none():
    rng = np.random.default_rng(6)
    P = 30
    lon = LON0 + rng.uniform(-0.05, 0.05, P)
    lat = LAT0 + rng.uniform(-0.05, 0.05, P)
    hd = PlaneDem().sample(lon, lat)
    seen = np.ones(P, bool)
    # The same error everywhere: correlated at every distance.
    state = State(bias=np.zeros((0, 6)), lon=lon, lat=lat, h=hd - 4.0)
    e, n = _km(lon, lat, 0.0, lat.mean())
    dmax = max(np.hypot(e[i] - e[j], n[i] - n[j]) for i in range(P) for j in range(P)) * 1000
    assert dc.dem_error_correlation_length(state, PlaneDem(), seen) == pytest.approx(dmax,
                                                                                     rel=1e-9)
    # A flat error of half a metre is measured as well.
    small = replace(state, h=hd - 0.5)
    assert dc.dem_error_correlation_length(small, PlaneDem(), seen) == pytest.approx(dmax,
                                                                                     rel=1e-9)
    # No error at all, all points at one place, too few points: not measured.
    assert dc.dem_error_correlation_length(replace(state, h=hd), PlaneDem(), seen) is None
    one = State(bias=np.zeros((0, 6)), lon=np.full(P, LON0), lat=np.full(P, LAT0),
                h=np.full(P, 0.0))
    assert dc.dem_error_correlation_length(one, PlaneDem(), seen) is None
    few = np.zeros(P, bool)
    few[:12] = True
    assert dc.dem_error_correlation_length(state, PlaneDem(), few) is not None
    few[11] = False
    assert dc.dem_error_correlation_length(state, PlaneDem(), few) is None


def test_many_points_are_sampled_with_a_fixed_seed(monkeypatch):
    """Beyond MAX_CORRELATION_POINTS a seeded sample (seed 0, in their
    order) of them is used: the same length every run, that of the sample."""
    rng = np.random.default_rng(8)
    P = 40
    lon = LON0 + rng.uniform(-0.06, 0.06, P)
    lat = LAT0 + rng.uniform(-0.04, 0.04, P)
    e, n = _km(lon, lat, LON0, LAT0)
    v = 3 * np.sin(1.2 * e) + rng.normal(0, 0.5, P)
    state = State(bias=np.zeros((0, 6)), lon=lon, lat=lat, h=PlaneDem().sample(lon, lat) - v)
    monkeypatch.setattr(dc, "MAX_CORRELATION_POINTS", 30)
    got = dc.dem_error_correlation_length(state, PlaneDem(), np.ones(P, bool))
    pick = np.sort(np.random.default_rng(0).choice(P, 30, replace=False))
    assert got == pytest.approx(_correlation_length(lon[pick], lat[pick], v[pick]), rel=1e-9)
    assert got != pytest.approx(_correlation_length(lon, lat, v), rel=1e-6)


def test_what_the_gcps_cannot_estimate_is_noted_with_the_count_and_the_limit():
    """A tilt left out for too few GCPs or too narrow a spread, and no
    correction at all with two GCPs, each said with the count and the limit
    (a limit that binds is reported, not silent); a tilt estimated is not
    noted."""
    glon, glat, gh = _gcps(4)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert fit.notes == ("no DEM tilt estimated: 4 GCPs with a DEM height, 5 needed",)
    glon, glat, gh = _gcps(5)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    share = 100 * np.ptp(glat) / np.ptp(state.lat)
    assert share < 50
    assert fit.notes == (f"no DEM tilt north estimated: the GCPs span {share:.0f} % of the "
                         "block's extent along it, 50 % needed",)
    glon, glat, gh = _gcps(6, spread_north=0.03)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    assert np.all(np.isfinite(fit.estimate)) and fit.notes == ()
    glon, glat, gh = _gcps(2)
    problem, _ = _problem(glon, glat, gh)
    assert dc.fit_dem_correction(problem, PlaneDem(), 4.0) is None
    assert dc.missing_correction_note(problem, PlaneDem()) == (
        "no DEM correction: 2 of the 2 GCPs with a DEM height, 3 needed (the DEM is the "
        "height datum)")
    # One of three GCPs off the DEM: two with a height.
    glon, glat, gh = _gcps(3)
    problem, _ = _problem(glon, glat, gh)
    east = PlaneDem(nodata_east=glon[1] + 1e-6)
    assert dc.fit_dem_correction(problem, east, 4.0) is None
    assert dc.missing_correction_note(problem, east).startswith(
        "no DEM correction: 2 of the 3 GCPs with a DEM height, 3 needed")
    free, _ = _problem(glon[:0], glat[:0], gh[:0])
    assert dc.missing_correction_note(free, PlaneDem()) == ""


def _rays(n, blunder=False, seed=4):
    """A DemScatter whose rays see heights at ``n`` points over the block
    (DEM + 2 m + 1 m of noise), and one 500 m off with ``blunder``."""
    from rpcblock.core.adjust.dem_scatter import DemScatter
    rng = np.random.default_rng(seed)
    lon = LON0 + rng.uniform(-0.07, 0.07, n + blunder)
    lat = LAT0 + rng.uniform(-0.04, 0.04, n + blunder)
    h = PlaneDem().sample(lon, lat) + 2.0 + rng.normal(0, 1.0, lon.size)
    if blunder:
        h[-1] += 500.0
    return DemScatter(sigma=1.0, offset=-2.0, n_points=lon.size, points=np.arange(lon.size),
                      scatter=1.0, ray_sigma=0.3, heights=np.stack([lon, lat, h], axis=1),
                      datum_sigma=0.5)


def test_the_rays_offset_below_its_points_limit_is_noted_with_the_count():
    """The rays' heights enter the DEM offset from MIN_CORRELATION_POINTS
    points on, counted after their blunders are clipped; below, the fit is
    the GCPs' alone (its numbers unchanged) and its notes say so with the
    count and the limit; without the rays' heights at all, too."""
    glon, glat, gh = _gcps(6, spread_north=0.03)
    problem, state = _problem(glon, glat, gh)
    fit = dc.fit_dem_correction(problem, PlaneDem(), 4.0, (state.lon, state.lat))
    for n, blunder in ((12, False), (12, True)):
        out, info = dc.with_rays_offset(fit, problem, PlaneDem(), _rays(n, blunder))
        assert info is not None and out.notes == fit.notes, (n, blunder)
    for n, blunder in ((11, False), (11, True), (3, False)):
        out, info = dc.with_rays_offset(fit, problem, PlaneDem(), _rays(n, blunder))
        assert info is None, (n, blunder)
        assert np.array_equal(out.applied, fit.applied) and np.array_equal(
            out.estimate, fit.estimate, equal_nan=True)
        assert out.notes == fit.notes + (
            f"the DEM offset from the GCPs alone, not the rays: {n} points the rays see "
            "heights at (on the DEM, within 3 sigmas of their median), 12 needed to measure "
            "the DEM error's correlation length",)
    out, info = dc.with_rays_offset(fit, problem, PlaneDem(), None)
    assert info is None and out.notes == fit.notes + (
        "the DEM offset from the GCPs alone: no heights measured by the rays",)
    out, info = dc.with_rays_offset(fit, problem, PlaneDem(), replace(_rays(20), heights=None))
    assert info is None and out.notes[-1].endswith("the rays' fit without the DEM failed")
